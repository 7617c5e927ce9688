//! Spec conformance: `tests/conformance.py`, a decoder of every frame kind written from
//! protocol/README.md alone, must read every golden frame and every variant example exactly as
//! the Rust decoder does, field for field (floats by their shortest round-trip digits), and
//! refuse what it refuses.
//! Skipped, with a note, when `python3` is not installed.

#![allow(clippy::unwrap_used)]

use hwlv_protocol::*;

mod common;

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Frames the decoder must refuse: each a golden frame with one thing wrong (resealed with its
/// checksum, so that it is refused for that thing), and one with a byte corrupted.
fn broken() -> Vec<(Vec<u8>, &'static str)> {
    let [sensing, commands, status] = [
        MessageKind::SensingState,
        MessageKind::LegCommands,
        MessageKind::PlannerStatus,
    ]
    .map(common::read_golden);
    let (sensing, commands, status) = (&sensing, &commands, &status);
    // The first byte of the body, after the header and its robot id.
    let body = |f: &[u8]| 29 + usize::from(f[12]);
    // The edit is made to the frame's content (before the checksum), which is then resealed.
    let edited = |f: &Vec<u8>, edit: &dyn Fn(&mut Vec<u8>)| {
        let mut f = f.clone();
        common::unseal(&mut f);
        edit(&mut f);
        common::seal(&mut f);
        f
    };
    let mut corrupted = sensing.clone();
    corrupted[20] ^= 0x01;
    let at_status = body(status);
    assert_eq!(
        status[at_status + 1],
        1,
        "the golden status has a lifted leg"
    );
    vec![
        (corrupted, "a flipped bit (the checksum does not match)"),
        (
            edited(sensing, &|f| f[4] = f[4].wrapping_add(1)),
            "a version other than the current one",
        ),
        (
            edited(sensing, &|f| f[7] = 1),
            "a reserved byte that is not 0",
        ),
        (
            edited(sensing, &|f| {
                let at = body(sensing);
                f[at..at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
            }),
            "a NaN",
        ),
        (edited(status, &|f| f[at_status] = 15), "a phase above 14"),
        (
            edited(status, &|f| f[at_status + 2] = 4),
            "a lifted_leg above 3",
        ),
        (
            edited(commands, &|f| f[body(commands)] = 9),
            "a command tag above 8",
        ),
        (edited(sensing, &|f| f.push(0)), "trailing bytes"),
    ]
}

#[test]
fn a_decoder_written_from_the_spec_reads_every_frame_as_the_crate_does() {
    let dir = common::manifest_dir().join("tests");
    let mut frames: Vec<Vec<u8>> = MessageKind::ALL.map(common::read_golden).to_vec();
    frames.extend(common::variant_examples().iter().map(encode));
    let refused = broken();
    let lines: Vec<String> = frames
        .iter()
        .chain(refused.iter().map(|(f, _)| f))
        .map(|f| hex(f))
        .collect();
    let input = std::env::temp_dir().join(format!("hwlv-conformance-{}.hex", std::process::id()));
    std::fs::write(&input, lines.join("\n")).unwrap();
    let stdout = common::python_stdout(&dir.join("conformance.py"), &input);
    let _ = std::fs::remove_file(&input);
    let Some(stdout) = stdout else { return };
    let got: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(got.len(), frames.len() + refused.len(), "{stdout}");
    for (i, (frame, python)) in frames.iter().zip(&got).enumerate() {
        // Both through JSON text: a float compares by its shortest round-trip digits, which
        // Python's repr and the crate's printer both write.
        let text = serde_json::to_string(&decode(frame).unwrap()).unwrap();
        let rust: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(
            python, &rust,
            "frame {i}: the spec's decoder and the crate disagree"
        );
    }
    for ((frame, what), python) in refused.iter().zip(&got[frames.len()..]) {
        assert!(decode(frame).is_err(), "the crate accepts {what}");
        assert!(
            python.get("refused").is_some(),
            "the spec's decoder accepts {what}: {python}"
        );
    }
}
