//! The point caches Blender 3.4's own exporters wrote (`data/pointcache/`, made by
//! `scripts/make-pointcache-data.py`): read by `rig::io::pointcache`, compared within 1e-6 with
//! the positions Blender evaluated (`expected.json`). No Blender is needed here.
use rig::io::pointcache::{read_point_cache, Pc2Timing, PointCache};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/pointcache")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(data().join("expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// `[frame][point][axis]` as f64.
fn positions(v: &Value) -> Vec<Vec<[f64; 3]>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|frame| {
            frame
                .as_array()
                .unwrap()
                .iter()
                .map(|p| {
                    let p = p.as_array().unwrap();
                    [p[0].as_f64().unwrap(), p[1].as_f64().unwrap(), p[2].as_f64().unwrap()]
                })
                .collect()
        })
        .collect()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

/// The largest distance per coordinate between the cache and the expected positions.
fn max_diff(c: &PointCache, want: &[Vec<[f64; 3]>]) -> f64 {
    assert_eq!(c.frames, want.len());
    let mut worst = 0.0f64;
    for (f, frame) in want.iter().enumerate() {
        assert_eq!(c.points, frame.len());
        for (p, w) in frame.iter().enumerate() {
            let got = c.position(f, p);
            for k in 0..3 {
                worst = worst.max((got[k] as f64 - w[k]).abs());
            }
        }
    }
    worst
}

fn file(name: &str) -> (PointCache, Value) {
    let e = expected();
    let c = read_point_cache(&data().join(name)).unwrap();
    (c, e["files"][name].clone())
}

#[test]
fn pointcache_blender_mdd_is_world_space_z_up_seconds() {
    let (c, want) = file("cube.mdd");
    assert_eq!((c.frames, c.points), (3, 8));
    assert_eq!(c.pc2, None);
    let d = max_diff(&c, &positions(&want["positions"]));
    assert!(d <= 1e-6, "cube.mdd differs from Blender's world positions by {d}");
    // Times: i / fps seconds from 0 (frames 1..3 at 24 fps), not frame numbers.
    let times = floats(&want["times"]);
    assert_eq!(times.len(), 3);
    for (got, want) in c.times.iter().zip(&times) {
        assert!((*got as f64 - want).abs() <= 1e-6, "{:?} vs {times:?}", c.times);
    }
    assert_eq!(c.times[0], 0.0);
}

#[test]
fn pointcache_blender_pc2_is_object_space_turned_y_up() {
    let e = expected();
    let (c, want) = file("cube.pc2");
    assert_eq!((c.frames, c.points), (3, 8));
    assert_eq!(c.pc2, Some(Pc2Timing { start_frame: 1.0, sample_rate: 1.0 }));
    assert_eq!(c.times, vec![1.0, 2.0, 3.0]);
    let d = max_diff(&c, &positions(&want["positions"]));
    assert!(d <= 1e-6, "cube.pc2 differs from Blender's positions by {d}");
    // "Convert to Y-up" (the default): Blender's object-space (x, y, z) is written (x, z, -y).
    let local = positions(&e["local"]);
    let turned: Vec<Vec<[f64; 3]>> =
        local.iter().map(|frame| frame.iter().map(|&[x, y, z]| [x, z, -y]).collect()).collect();
    let d = max_diff(&c, &turned);
    assert!(d <= 1e-6, "cube.pc2 is not (x, z, -y) of the object-space mesh: {d}");
}

#[test]
fn pointcache_blender_pc2_half_frame_samples_in_world_space() {
    let (c, want) = file("cube-world-half.pc2");
    assert_eq!((c.frames, c.points), (5, 8));
    assert_eq!(c.pc2, Some(Pc2Timing { start_frame: 1.0, sample_rate: 0.5 }));
    assert_eq!(c.times, vec![1.0, 1.5, 2.0, 2.5, 3.0]);
    let d = max_diff(&c, &positions(&want["positions"]));
    assert!(d <= 1e-6, "cube-world-half.pc2 differs from Blender's positions by {d}");
    // World space, Z-up: its whole frames are the MDD's frames.
    let (mdd, _) = file("cube.mdd");
    for (f, g) in [(0, 0), (2, 1), (4, 2)] {
        for p in 0..8 {
            assert_eq!(c.position(f, p), mdd.position(g, p), "sample {f}, point {p}");
        }
    }
}

#[test]
fn pointcache_blender_files_round_trip_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["cube.mdd", "cube.pc2", "cube-world-half.pc2"] {
        let src = data().join(name);
        let c = read_point_cache(&src).unwrap();
        let out = dir.path().join(name);
        if name.ends_with(".mdd") {
            rig::io::pointcache::write_mdd(&out, &c).unwrap();
        } else {
            rig::io::pointcache::write_pc2(&out, &c).unwrap();
        }
        assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&src).unwrap(), "{name}");
    }
}
