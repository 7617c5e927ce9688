//! Runs the README's Python recipe (through `tests/decode_sensor_readings.py`) on the golden
//! `SensorReadings` frame and checks that it reads exactly what the Rust decoder reads.
//! Skipped, with a note, when `python3` is not installed.

#![allow(clippy::unwrap_used)]

use hwlv_protocol::*;

mod common;

/// `name value...` lines, as the Python script prints them.
fn expected_lines(m: &SensorReadings) -> Vec<(String, Vec<String>)> {
    let mut out = vec![
        ("robot".to_owned(), vec![m.header.robot.to_string()]),
        ("seq".to_owned(), vec![m.header.seq.to_string()]),
        (
            "sim_time_ns".to_owned(),
            vec![m.header.sim_time_ns.to_string()],
        ),
    ];
    let floats = |v: &[f64]| v.iter().map(|x| format!("{:e}", x)).collect::<Vec<_>>();
    for (i, leg) in m.legs.iter().enumerate() {
        let fields: [(&str, &[f64]); 7] = [
            ("joint_angles_rad", &leg.joint_angles_rad),
            ("joint_rates_rad_s", &leg.joint_rates_rad_s),
            ("wheel_angle_rad", &[leg.wheel_angle_rad]),
            ("wheel_rate_rad_s", &[leg.wheel_rate_rad_s]),
            ("spring_extension_m", &[leg.spring_extension_m]),
            ("spring_torsion_rad", &[leg.spring_torsion_rad]),
            ("joint_goals_rad", &leg.joint_goals_rad),
        ];
        for (name, values) in fields {
            out.push((format!("legs[{i}].{name}"), floats(values)));
        }
    }
    for (name, value) in [
        ("roll_rad", m.imu.roll_rad),
        ("pitch_rad", m.imu.pitch_rad),
        ("roll_rate_rad_s", m.imu.roll_rate_rad_s),
        ("pitch_rate_rad_s", m.imu.pitch_rate_rad_s),
    ] {
        out.push((format!("imu.{name}"), floats(&[value])));
    }
    // Python prints a bool as True or False.
    let holding = if m.drives_holding { "True" } else { "False" };
    out.push(("drives_holding".to_owned(), vec![holding.to_owned()]));
    out
}

#[test]
fn python_recipe_decodes_the_golden_sensor_readings() {
    let dir = common::manifest_dir().join("tests");
    let golden = common::golden_path(MessageKind::SensorReadings);
    let Some(stdout) = common::python_stdout(&dir.join("decode_sensor_readings.py"), &golden)
    else {
        return;
    };
    let bytes = common::read_golden(MessageKind::SensorReadings);
    let Ok(Message::SensorReadings(rust)) = decode(&bytes) else {
        panic!("golden sensor_readings does not decode")
    };
    assert_eq!(rust, common::sensor_readings());

    let expected = expected_lines(&rust);
    let got: Vec<&str> = stdout.lines().collect();
    assert_eq!(got.len(), expected.len(), "python printed:\n{stdout}");
    for (line, (name, values)) in got.iter().zip(&expected) {
        let mut words = line.split(' ');
        assert_eq!(words.next(), Some(name.as_str()), "{line}");
        let words: Vec<&str> = words.collect();
        assert_eq!(words.len(), values.len(), "{line}");
        for (w, v) in words.iter().zip(values) {
            match (w.parse::<f64>(), v.parse::<f64>()) {
                // Compare floats bit for bit (Python repr and Rust differ in notation only).
                (Ok(a), Ok(b)) if name != "robot" => {
                    assert_eq!(a.to_bits(), b.to_bits(), "{name}: python {w}, rust {v}")
                }
                _ => assert_eq!(w, v, "{name}"),
            }
        }
    }
}
