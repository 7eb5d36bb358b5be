//! Maya MEL export: a golden file on a small hand-built rig, and the expressions' numbers
//! evaluated back against the controllers (so the golden cannot freeze a wrong conversion).
//! Regenerate the golden with `UPDATE_GOLDEN=1 cargo test -p rig --test export_maya`.
mod export_support;

use nalgebra::Vector3;
use rig::io::maya::{mel_script, write_mel, MayaConfig, MayaError};
use rig::model::{Controller, PolyTerm, Rig};
use std::path::Path;

/// A smaller rig than the glTF tests' (the golden stays readable): the same chain and helpers,
/// a 3 x 4 cylinder.
fn small_rig() -> Rig {
    export_support::rig_with(3, 4)
}

#[test]
fn mel_matches_golden() {
    let text = mel_script(&small_rig(), &MayaConfig::default()).unwrap();
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/small_rig.mel");
    if std::env::var_os("UPDATE_GOLDEN").is_some() {
        std::fs::write(&golden, &text).unwrap();
    }
    let want = std::fs::read_to_string(&golden).expect("golden file (UPDATE_GOLDEN=1 writes it)");
    if text != want {
        for (n, (a, b)) in text.lines().zip(want.lines()).enumerate() {
            if a != b {
                panic!("line {}: got\n{a}\nwant\n{b}", n + 1);
            }
        }
        panic!("line counts differ: {} vs {}", text.lines().count(), want.lines().count());
    }
}

/// Parses `helper.attr = c0 + c1 * a.rotateX + c2 * a.rotateX * b.rotateY - ...;` into the
/// constant and `(coefficient, attribute names)` terms.
fn parse_expression(rhs: &str) -> (f64, Vec<(f64, Vec<String>)>) {
    let rhs = rhs.trim().trim_end_matches(';');
    // Split into signed summands: "a * x - b * y" -> ["a * x", "-b * y"].
    let mut constant = 0.0;
    let mut terms = Vec::new();
    let spaced = rhs.replace(" + ", " ~+").replace(" - ", " ~-");
    for summand in spaced.split(" ~") {
        let (sign, body) = match summand.strip_prefix('+') {
            Some(b) => (1.0, b),
            None => match summand.strip_prefix('-') {
                Some(b) => (-1.0, b),
                None => (1.0, summand),
            },
        };
        let mut factors = body.split(" * ");
        let c: f64 = factors.next().unwrap().parse().unwrap_or_else(|e| panic!("{body:?}: {e}"));
        let names: Vec<String> = factors.map(str::to_string).collect();
        if names.is_empty() {
            constant += sign * c;
        } else {
            terms.push((sign * c, names));
        }
    }
    (constant, terms)
}

#[test]
fn expressions_evaluate_to_the_controllers_in_maya_units() {
    let rig = export_support::rig();
    let text = mel_script(&rig, &MayaConfig::default()).unwrap();
    let sk = &rig.skeleton;
    let rest = sk.rest_world_transforms();
    let deg = 180.0 / std::f64::consts::PI;
    let pose = [0.37, -0.21, 1.3];
    let attr_value = |name: &str| -> f64 {
        let d = sk
            .dof_names()
            .iter()
            .position(|n| n == name)
            .unwrap_or_else(|| panic!("{name} is not a DOF"));
        pose[d] * deg
    };
    let mut seen = 0;
    for (h, hb) in rig.helpers.iter().enumerate() {
        let want = rig.controllers[h].channels(&pose);
        let local_t = (rest[hb.parent].inverse() * hb.rest).translation.vector;
        for (c, attr) in ["translateX", "translateY", "translateZ", "rotateX", "rotateY", "rotateZ"]
            .iter()
            .enumerate()
        {
            let key = format!("-string \"{}.{attr} = ", hb.name);
            let line = text
                .lines()
                .find(|l| l.contains(&key))
                .unwrap_or_else(|| panic!("no expression for {}.{attr}", hb.name));
            let rhs = line.split(&key).nth(1).unwrap().trim_end_matches("\";");
            let (k, terms) = parse_expression(rhs);
            let value = k + terms
                .iter()
                .map(|(c, names)| c * names.iter().map(|n| attr_value(n)).product::<f64>())
                .sum::<f64>();
            let expect = if c < 3 { 100.0 * (local_t[c] + want[c]) } else { deg * want[c] };
            assert!(
                (value - expect).abs() < 1e-6 * (1.0 + expect.abs()),
                "{}.{attr}: {value} vs {expect}",
                hb.name
            );
            seen += 1;
        }
    }
    assert_eq!(seen, 6 * rig.helpers.len());
    assert!(text.contains("currentUnit -linear cm -angle deg;"));
    assert!(text.contains("1 rig metre = 100 cm"));
    // Helpers are parented under their parent joints.
    assert!(text.contains("parent -relative \"helper1\" \"knee\";"));
    assert!(text.contains("parent -relative \"helper2\" \"hip\";"));
}

#[test]
fn first_order_rotation_map_error_is_as_documented() {
    // rotate = (180/pi) w as XYZ Euler vs exp([w]x): angle between them <= |w|^2 / 2.
    for w in [
        Vector3::new(0.1, 0.0, 0.0),
        Vector3::new(0.05, -0.07, 0.03),
        Vector3::new(0.12, 0.1, -0.09),
    ] {
        let exact = nalgebra::UnitQuaternion::from_scaled_axis(w);
        let approx = rig::skeleton::euler_xyz([w.x, w.y, w.z]);
        let err = exact.angle_to(&approx);
        assert!(err <= 0.5 * w.norm_squared() + 1e-12, "|w| = {}: error {err}", w.norm());
    }
}

#[test]
fn bad_names_and_config_are_errors() {
    let mut r = small_rig();
    r.helpers[0].name = "helper 1".into();
    assert!(matches!(
        mel_script(&r, &MayaConfig::default()),
        Err(MayaError::Name { what: "helper", index: 0, .. })
    ));
    let mut r = small_rig();
    r.helpers[1].name = "knee".into();
    assert!(matches!(
        mel_script(&r, &MayaConfig::default()),
        Err(MayaError::DuplicateName { helper: 1, .. })
    ));
    let mut r = small_rig();
    r.controllers[0] =
        Controller { terms: vec![PolyTerm::Linear { d: 9 }], coefficients: vec![[0.0; 6]] };
    assert!(matches!(mel_script(&r, &MayaConfig::default()), Err(MayaError::Model(_))));
    let e =
        mel_script(&small_rig(), &MayaConfig { centimetres_per_unit: 0.0, ..Default::default() });
    assert!(matches!(e, Err(MayaError::Config(_))));
    let dir = tempfile::tempdir().unwrap();
    let mut r = small_rig();
    r.skeleton.joints[0].name = "1hip".into();
    let p = dir.path().join("x.mel");
    let e = write_mel(&p, &r, &MayaConfig::default()).unwrap_err().to_string();
    assert!(e.contains("x.mel") && e.contains("1hip"), "{e}");
    assert!(!p.exists());
}
