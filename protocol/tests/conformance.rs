//! Spec conformance: `tests/conformance.py`, a decoder of every frame kind written from
//! protocol/README.md alone, must read every golden frame and every variant example exactly as
//! the Rust decoder does, field for field (floats by their shortest round-trip digits), and
//! refuse what it refuses.
//! Skipped, with a note, when `python3` is not installed.

#![allow(clippy::unwrap_used)]

use std::process::Command;

use hwlv_protocol::*;

mod common;

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(text: &str) -> Vec<u8> {
    let h: String = text.split_whitespace().collect();
    (0..h.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&h[i..i + 2], 16).unwrap())
        .collect()
}

/// Frames the decoder must refuse: each golden frame with one thing wrong.
fn broken(frames: &[Vec<u8>]) -> Vec<(Vec<u8>, &'static str)> {
    let sensing = &frames[3];
    let status = &frames[5];
    let commands = &frames[4];
    let body = |f: &[u8]| 29 + usize::from(f[12]);
    let mut out = Vec::new();
    let mut f = sensing.clone();
    f[4] = f[4].wrapping_add(1);
    out.push((f, "a version other than the current one"));
    let mut f = sensing.clone();
    f[7] = 1;
    out.push((f, "a reserved byte that is not 0"));
    let mut f = sensing.clone();
    let at = body(&f);
    f[at..at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    out.push((f, "a NaN"));
    let mut f = status.clone();
    let at = body(&f);
    f[at] = 15;
    out.push((f, "a phase above 14"));
    let mut f = status.clone();
    let at = body(&f);
    assert_eq!(f[at + 1], 1, "the golden status has a lifted leg");
    f[at + 2] = 4;
    out.push((f, "a lifted_leg above 3"));
    let mut f = commands.clone();
    let at = body(&f);
    f[at] = 9;
    out.push((f, "a command tag above 8"));
    let mut f = sensing.clone();
    f.push(0);
    out.push((f, "trailing bytes"));
    out
}

#[test]
fn a_decoder_written_from_the_spec_reads_every_frame_as_the_crate_does() {
    let dir = common::manifest_dir().join("tests");
    let golden: Vec<Vec<u8>> = [
        "sensor_readings",
        "ground_truth",
        "joint_targets",
        "sensing_state",
        "leg_commands",
        "planner_status",
        "barrier",
    ]
    .iter()
    .map(|k| unhex(&std::fs::read_to_string(dir.join(format!("golden/{k}.hex"))).unwrap()))
    .collect();
    let mut frames = golden.clone();
    frames.extend(common::variant_examples().iter().map(encode));
    let refused = broken(&golden);
    let lines: Vec<String> = frames
        .iter()
        .chain(refused.iter().map(|(f, _)| f))
        .map(|f| hex(f))
        .collect();
    let input = std::env::temp_dir().join(format!("hwlv-conformance-{}.hex", std::process::id()));
    std::fs::write(&input, lines.join("\n")).unwrap();
    let output = match Command::new("python3")
        .arg(dir.join("conformance.py"))
        .arg(&input)
        .output()
    {
        Ok(output) => output,
        Err(e) => {
            println!("note: python3 not available ({e}); skipping the conformance test");
            return;
        }
    };
    let _ = std::fs::remove_file(&input);
    assert!(
        output.status.success(),
        "conformance.py failed: {}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    let stdout = String::from_utf8(output.stdout).unwrap();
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
