//! Golden bytes: the wire encoding of one fixed example of each message is checked in as hex
//! under `tests/golden/<kind>.hex`. A change to the encoding must be deliberate: bump
//! `PROTOCOL_VERSION`, update `protocol/README.md`, then regenerate the files with
//! `HWLV_BLESS_GOLDEN=1 cargo test --release -p hwlv-protocol --test golden`.

#![allow(clippy::unwrap_used)]

use hwlv_protocol::*;

mod common;

/// Lowercase hex, 32 bytes per line.
fn to_hex(bytes: &[u8]) -> String {
    let mut out = String::new();
    for line in bytes.chunks(32) {
        for b in line {
            out.push_str(&format!("{b:02x}"));
        }
        out.push('\n');
    }
    out
}

#[test]
fn encoding_matches_golden_bytes() {
    let bless = std::env::var_os("HWLV_BLESS_GOLDEN").is_some();
    for msg in common::golden_examples() {
        let kind = msg.kind();
        let bytes = encode(&msg);
        if bless {
            std::fs::write(common::golden_path(kind), to_hex(&bytes)).unwrap();
            continue;
        }
        let golden = common::read_golden(kind);
        assert!(
            bytes == golden,
            "wire encoding of {kind} changed — bump PROTOCOL_VERSION and update \
             protocol/README.md and the golden files\n(golden file {})\nnow:\n{}",
            common::golden_path(kind).display(),
            to_hex(&bytes)
        );
    }
}

#[test]
fn golden_files_still_decode_to_the_examples() {
    for msg in common::golden_examples() {
        let kind = msg.kind();
        let golden = common::read_golden(kind);
        assert_eq!(
            decode(&golden).as_ref(),
            Ok(&msg),
            "golden file of {kind} no longer decodes to its example"
        );
        let (peeked_kind, header) = peek_header(&golden).unwrap();
        assert_eq!(peeked_kind, kind);
        assert_eq!(&header, msg.header());
    }
}

#[test]
fn golden_frames_carry_the_current_version() {
    for kind in MessageKind::ALL {
        let golden = common::read_golden(kind);
        assert_eq!(&golden[0..4], b"HWLV");
        assert_eq!(
            u16::from_le_bytes([golden[4], golden[5]]),
            PROTOCOL_VERSION,
            "golden file of {kind} has another version: regenerate the golden files"
        );
        assert_eq!(golden[6], kind.code());
    }
}
