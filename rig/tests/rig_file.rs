//! rig.json: exact round trip and validation on read.
mod common;
use common::*;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rig::io::rig_file::{read_rig, write_rig};
use rig::{Controller, HelperBone, PolyTerm, Rig, SparseWeights};

fn small_rig() -> Rig {
    let ds = small_dataset(1);
    let n = ds.vertex_count();
    let mut bones = Vec::new();
    let mut weights = Vec::new();
    for i in 0..n {
        let w = (i as f64 / n as f64) / 3.0;
        bones.extend([0, 2]);
        weights.extend([1.0 - w, w]);
    }
    Rig {
        skeleton: ds.skeleton,
        bind: ds.bind,
        helpers: vec![HelperBone {
            name: "helper1".into(),
            parent: 1,
            rest: Isometry3::from_parts(
                Translation3::new(0.1, 1.0 / 3.0, -0.0),
                UnitQuaternion::from_euler_angles(0.3, -0.1, 0.7),
            ),
        }],
        weights: SparseWeights { influences: 2, bones, weights },
        controllers: vec![Controller {
            terms: vec![
                PolyTerm::Constant,
                PolyTerm::Linear { d: 2 },
                PolyTerm::Cross { a: 0, b: 2 },
            ],
            coefficients: vec![
                [0.1, 0.0, 0.0, 1e-17, 0.0, 0.0],
                [0.0, 1.0 / 7.0, 0.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, -2.5e-5, 0.0, 0.0, 3.0],
            ],
            log_scale: Vec::new(),
        }],
        dynamics: Vec::new(),
    }
}

#[test]
fn rig_round_trips_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rig.json");
    let r = small_rig();
    write_rig(&p, &r).unwrap();
    let back = read_rig(&p).unwrap();
    assert_eq!(back, r);
    assert_eq!(
        back.weights.weights.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
        r.weights.weights.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
    );
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.contains("\"schema\": \"helperbones.rig\""));
}

/// A rigid rig is version 1 without a trace of the scale channel (today's bytes); a rig with a
/// scaling helper is version 2, round-trips exactly, and is refused if it claims version 1.
#[test]
fn scaling_rigs_are_version_2_and_rigid_rigs_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rig.json");
    write_rig(&p, &small_rig()).unwrap();
    let rigid = std::fs::read_to_string(&p).unwrap();
    assert!(rigid.contains("\"version\": 1,") && !rigid.contains("log_scale"), "{rigid}");
    let mut r = small_rig();
    r.controllers[0].log_scale = vec![0.0, 0.2, -1.0 / 3.0];
    write_rig(&p, &r).unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.contains("\"version\": 2,") && text.contains("\"log_scale\""));
    let back = read_rig(&p).unwrap();
    assert_eq!(back, r);
    std::fs::write(&p, text.replace("\"version\": 2", "\"version\": 1")).unwrap();
    let e = read_rig(&p).unwrap_err().to_string();
    assert!(e.contains("version") && e.contains("log_scale"), "{e}");
}

#[test]
fn invalid_rigs_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rig.json");
    let mut r = small_rig();
    r.weights.weights[0] = 0.5; // vertex 0 no longer sums to 1
    assert!(write_rig(&p, &r).is_err());
    write_rig(&p, &small_rig()).unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["rig"]["helpers"][0]["parent"] = 9.into();
    std::fs::write(&p, serde_json::to_vec(&v).unwrap()).unwrap();
    let e = read_rig(&p).unwrap_err().to_string();
    assert!(e.contains("rig.json") && e.contains("helper 0"), "{e}");
    std::fs::write(&p, text.replace("helperbones.rig", "helperbones.other")).unwrap();
    assert!(read_rig(&p).unwrap_err().to_string().contains("schema"));
    std::fs::write(&p, text.replace("\"version\": 1", "\"version\": 3")).unwrap();
    assert!(read_rig(&p).unwrap_err().to_string().contains("version"));
    std::fs::write(&p, &text[..text.len() / 2]).unwrap();
    assert!(read_rig(&p).unwrap_err().to_string().contains("rig.json"));
}
