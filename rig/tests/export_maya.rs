//! Maya MEL export: a golden file on a small hand-built rig, and the expressions' polynomials
//! evaluated back against the controllers (so the golden cannot freeze a wrong conversion; the
//! whole script is read back and deformed in `tests/maya.rs`).
//! Regenerate the golden with `UPDATE_GOLDEN=1 cargo test -p rig --test export_maya`.
mod export_support;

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
fn expressions_evaluate_to_the_controllers() {
    let rig = export_support::rig();
    let text = mel_script(&rig, &MayaConfig::default()).unwrap();
    let sk = &rig.skeleton;
    let rest = sk.rest_world_transforms();
    let pose = [0.37, -0.21, 1.3];
    let mut seen = 0;
    for (h, hb) in rig.helpers.iter().enumerate() {
        // The expression's lines: `    "float $dx = ...;\n" +`.
        let head = format!("expression -name \"{}_controller\"", hb.name);
        let body: Vec<&str> = text
            .lines()
            .skip_while(|l| !l.starts_with(&head))
            .skip(1)
            .take_while(|l| l.starts_with("    \""))
            .map(|l| l.trim().trim_start_matches('"').split("\\n\"").next().unwrap())
            .collect();
        assert!(!body.is_empty(), "no expression for {}", hb.name);
        // `$tD = deg_to_rad(joint.rotateX)`: the DOF's Maya attribute, in radians.
        for l in body.iter().filter(|l| l.starts_with("float $t")) {
            let (var, rhs) = l.trim_start_matches("float $t").split_once(" = ").unwrap();
            let d: usize = var.parse().unwrap();
            assert_eq!(rhs, format!("deg_to_rad({});", sk.dof_name(d)));
        }
        let value = |name: &str| -> f64 {
            let d: usize = name.trim_start_matches("$t").parse().unwrap();
            pose[d]
        };
        let want = rig.controllers[h].channels(&pose);
        for (c, v) in ["dx", "dy", "dz", "wx", "wy", "wz"].iter().enumerate() {
            let key = format!("float ${v} = ");
            let line = body.iter().find(|l| l.starts_with(&key)).unwrap();
            let (k, terms) = parse_expression(&line[key.len()..]);
            let got = k + terms
                .iter()
                .map(|(c, names)| c * names.iter().map(|n| value(n)).product::<f64>())
                .sum::<f64>();
            assert!((got - want[c]).abs() < 1e-8, "{}.{v}: {got} vs {}", hb.name, want[c]);
            seen += 1;
        }
        let t = (rest[hb.parent].inverse() * hb.rest).translation.vector;
        for (c, a) in ["X", "Y", "Z"].iter().enumerate() {
            let line = format!(
                "{}.translate{a} = {} + 100 * $d{};",
                hb.name,
                rig::io::maya::fmt_num(100.0 * t[c], 9),
                a.to_lowercase()
            );
            assert!(body.contains(&line.as_str()), "{line}");
        }
        assert!(body.contains(&format!("{}.rotateX = rad_to_deg($rx);", hb.name).as_str()));
    }
    assert_eq!(seen, 6 * rig.helpers.len());
    assert!(text.contains("currentUnit -linear cm -angle deg;"));
    assert!(text.contains("1 rig metre = 100 cm"));
    // Helpers are parented under their parent joints.
    assert!(text.contains("parent -relative \"helper1\" \"knee\";"));
    assert!(text.contains("parent -relative \"helper2\" \"hip\";"));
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
    r.controllers[0] = Controller {
        terms: vec![PolyTerm::Linear { d: 9 }],
        coefficients: vec![[0.0; 6]],
        log_scale: Vec::new(),
    };
    assert!(matches!(mel_script(&r, &MayaConfig::default()), Err(MayaError::Model(_))));
    let e =
        mel_script(&small_rig(), &MayaConfig { centimetres_per_unit: 0.0, ..Default::default() });
    assert!(matches!(e, Err(MayaError::Config(_))));
    let mut r = small_rig();
    r.helpers[0].name = "helperbonesMesh".into();
    assert!(matches!(
        mel_script(&r, &MayaConfig::default()),
        Err(MayaError::ReservedName { what: "helper", index: 0, .. })
    ));
    let mut r = small_rig();
    r.skeleton.dofs.push(r.skeleton.dofs[0].clone());
    let e = mel_script(&r, &MayaConfig::default()).unwrap_err();
    assert!(matches!(e, MayaError::SharedChannel { dof: 3, first: 0, .. }), "{e}");
    assert!(e.to_string().contains("hip.rotateX"), "{e}");
    let mut r = small_rig();
    r.bind.triangles.clear();
    assert_eq!(mel_script(&r, &MayaConfig::default()), Err(MayaError::NoTriangles));
    let dir = tempfile::tempdir().unwrap();
    let mut r = small_rig();
    r.skeleton.joints[0].name = "1hip".into();
    let p = dir.path().join("x.mel");
    let e = write_mel(&p, &r, &MayaConfig::default()).unwrap_err().to_string();
    assert!(e.contains("x.mel") && e.contains("1hip"), "{e}");
    assert!(!p.exists());
}
