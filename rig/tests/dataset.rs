//! The dataset directory: bit-exact round trip, and every kind of damage gives an error that
//! names the file (and field), never a panic.
mod common;
use common::*;
use rig::io::atomic::sha256_file;
use rig::io::dataset_dir::{read_dataset, write_dataset};
use rig::Dataset;
use std::path::Path;

fn assert_bit_identical(a: &Dataset, b: &Dataset) {
    let bits64 = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let pos =
        |d: &Dataset| d.bind.positions.iter().flat_map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>();
    assert_eq!(bits64(&pos(a)), bits64(&pos(b)), "bind positions");
    assert_eq!(a.bind.triangles, b.bind.triangles);
    assert_eq!(bits64(&a.poses), bits64(&b.poses), "poses");
    let bits32 = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits32(&a.offsets), bits32(&b.offsets), "offsets");
    for (ja, jb) in a.skeleton.joints.iter().zip(&b.skeleton.joints) {
        assert_eq!((&ja.name, ja.parent), (&jb.name, jb.parent));
        assert_eq!(bits64(ja.translation.as_slice()), bits64(jb.translation.as_slice()));
        assert_eq!(bits64(ja.orient.coords.as_slice()), bits64(jb.orient.coords.as_slice()));
    }
    for (da, db) in a.skeleton.dofs.iter().zip(&b.skeleton.dofs) {
        assert_eq!((da.joint, da.channel), (db.joint, db.channel));
        assert_eq!(
            (da.lower.to_bits(), da.upper.to_bits()),
            (db.lower.to_bits(), db.upper.to_bits())
        );
    }
    for (sa, sb) in a.status.iter().zip(&b.status) {
        assert_eq!(sa.residual.to_bits(), sb.residual.to_bits());
    }
    assert_eq!(a, b);
}

fn written(k: usize) -> (tempfile::TempDir, std::path::PathBuf, Dataset) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    let ds = small_dataset(k);
    write_dataset(&dir, &ds).unwrap();
    (tmp, dir, ds)
}

/// Rewrites `file`'s sha256 and size in dataset.json to match its current content.
fn rehash(dir: &Path, file: &str) {
    let mpath = dir.join("dataset.json");
    let mut m: serde_json::Value = serde_json::from_slice(&std::fs::read(&mpath).unwrap()).unwrap();
    let p = dir.join(file);
    m["files"][file]["sha256"] = sha256_file(&p).unwrap().into();
    m["files"][file]["bytes"] = std::fs::metadata(&p).unwrap().len().into();
    std::fs::write(&mpath, serde_json::to_vec_pretty(&m).unwrap()).unwrap();
}

fn err_of(dir: &Path) -> String {
    let r = std::panic::catch_unwind(|| read_dataset(dir));
    match r {
        Ok(Ok(_)) => panic!("the damaged dataset was accepted"),
        Ok(Err(e)) => e.to_string(),
        Err(_) => panic!("read_dataset panicked"),
    }
}

#[test]
fn written_and_read_back_is_bit_identical() {
    let (_t, dir, ds) = written(7);
    let back = read_dataset(&dir).unwrap();
    assert_bit_identical(&ds, &back);
    let names: Vec<String> = {
        let mut v: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(names, ["bind.glb", "dataset.json", "poses.csv", "shapes.exr"]);
    // Rewriting over an existing dataset replaces it and leaves no temporary directories.
    let ds2 = small_dataset(3);
    write_dataset(&dir, &ds2).unwrap();
    assert_bit_identical(&ds2, &read_dataset(&dir).unwrap());
    let left: Vec<_> =
        std::fs::read_dir(dir.parent().unwrap()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left.len(), 1, "{left:?}");
}

#[test]
fn manifest_records_the_format() {
    let (_t, dir, ds) = written(5);
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(m["schema"], "helperbones.dataset");
    assert_eq!(m["version"], 1);
    assert_eq!(m["counts"]["examples"], 5);
    assert_eq!(m["counts"]["vertices"], ds.vertex_count());
    assert_eq!(m["counts"]["triangles"], ds.bind.triangle_count());
    assert_eq!(m["counts"]["dofs"], 3);
    assert_eq!(m["units"]["length"], "metres");
    assert_eq!(m["up_axis"], "Y");
    assert_eq!(m["dofs"][2]["name"], "knee.rotateX");
    assert!((m["dofs"][2]["upper_degrees"].as_f64().unwrap() - 150.0).abs() < 1e-9);
    assert_eq!(m["examples"][1]["converged"], false);
    assert_eq!(m["provenance"]["seed"], 42);
    for f in ["bind.glb", "poses.csv", "shapes.exr"] {
        assert_eq!(m["files"][f]["sha256"].as_str().unwrap(), sha256_file(&dir.join(f)).unwrap());
    }
    let csv = std::fs::read_to_string(dir.join("poses.csv")).unwrap();
    assert_eq!(csv.lines().next().unwrap(), "hip.rotateX,hip.rotateZ,knee.rotateX");
    assert_eq!(csv.lines().count(), 6);
}

#[test]
fn shapes_exr_opens_in_exrheader() {
    let (_t, dir, ds) = written(3);
    let exe = Path::new("/usr/bin/exrheader");
    let exe = if exe.exists() {
        exe.to_path_buf()
    } else {
        match std::process::Command::new("exrheader").arg("--help").output() {
            Ok(_) => "exrheader".into(),
            Err(_) => {
                eprintln!("note: exrheader is not installed; skipping");
                return;
            }
        }
    };
    let out = std::process::Command::new(exe).arg(dir.join("shapes.exr")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("zip"), "{text}");
    assert!(
        text.contains("scanline") || text.contains("scan line") || !text.contains("tile"),
        "{text}"
    );
    assert!(
        text.contains("vat.vertexCount") && text.contains(&ds.vertex_count().to_string()),
        "{text}"
    );
    assert!(text.contains("vat.frameCount"), "{text}");
    assert!(text.contains("vat.boundsMin"), "{text}");
    let w = ds.vertex_count() - 1;
    assert!(text.contains(&format!("(0 0) - ({w} 2)")), "{text}");
}

#[test]
fn shapes_exr_opens_in_python_openexr() {
    let ok = std::process::Command::new("python3")
        .args(["-c", "import OpenEXR"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        eprintln!("note: Python's OpenEXR is not installed; skipping");
        return;
    }
    let (_t, dir, ds) = written(3);
    let script = "import sys, OpenEXR\nf = OpenEXR.InputFile(sys.argv[1])\nh = f.header()\ndw = h['dataWindow']\nprint(dw.max.x - dw.min.x + 1, dw.max.y - dw.min.y + 1, sorted(h['channels'].keys()))\n";
    let out = std::process::Command::new("python3")
        .args(["-c", script])
        .arg(dir.join("shapes.exr"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.starts_with(&format!("{} 3 ['B', 'G', 'R']", ds.vertex_count())), "{text}");
}

#[test]
fn truncated_shapes_exr_names_the_file() {
    let (_t, dir, _) = written(4);
    let p = dir.join("shapes.exr");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let e = err_of(&dir);
    assert!(e.contains("shapes.exr") && e.contains("bytes"), "{e}");
    // Even with the manifest updated to match, the truncated file is an error, not a panic.
    rehash(&dir, "shapes.exr");
    let e = err_of(&dir);
    assert!(e.contains("shapes.exr"), "{e}");
}

#[test]
fn altered_shapes_exr_names_the_file() {
    let (_t, dir, _) = written(4);
    let p = dir.join("shapes.exr");
    let mut bytes = std::fs::read(&p).unwrap();
    let at = bytes.len() - 40;
    bytes[at] ^= 0x10;
    std::fs::write(&p, &bytes).unwrap();
    let e = err_of(&dir);
    assert!(e.contains("shapes.exr") && e.contains("sha256"), "{e}");
    // With the hash updated, the broken compressed data (or the value it decodes to) is found.
    rehash(&dir, "shapes.exr");
    let r = std::panic::catch_unwind(|| read_dataset(&dir)).expect("no panic");
    if let Err(e) = r {
        eprintln!("altered, rehashed: {e}");
        assert!(e.to_string().contains("shapes.exr"), "{e}");
    } else {
        // ZIP data can decode to other finite floats; then the values must differ.
        let back = r.unwrap();
        let orig = small_dataset(4);
        assert_ne!(back.offsets, orig.offsets, "a flipped bit changed nothing");
    }
}

#[test]
fn nan_in_a_frame_names_the_file_and_element() {
    let (_t, dir, ds) = written(4);
    // A NaN in the offsets of frame 2, vertex 5, written as a valid EXR with the hash updated.
    let mut off = ds.offsets.clone();
    off[(2 * ds.vertex_count() + 5) * 3 + 1] = f32::NAN;
    // write_vat refuses NaN, so write the file with the exr crate directly.
    write_raw_exr(&dir.join("shapes.exr"), ds.vertex_count(), 4, &off);
    rehash(&dir, "shapes.exr");
    let e = err_of(&dir);
    assert!(e.contains("shapes.exr") && e.contains("frame 2 vertex 5"), "{e}");
    // A NaN in poses.csv.
    let (_t2, dir2, _) = written(4);
    let csv = std::fs::read_to_string(dir2.join("poses.csv")).unwrap();
    let mut lines: Vec<String> = csv.lines().map(String::from).collect();
    let mut cells: Vec<&str> = lines[3].split(',').collect();
    cells[1] = "NaN";
    lines[3] = cells.join(",");
    std::fs::write(dir2.join("poses.csv"), lines.join("\n") + "\n").unwrap();
    rehash(&dir2, "poses.csv");
    let e = err_of(&dir2);
    assert!(e.contains("poses.csv") && e.contains("row 2") && e.contains("hip.rotateZ"), "{e}");
}

/// An EXR in the VAT layout with whatever values (NaN allowed), via the exr crate.
fn write_raw_exr(path: &Path, i: usize, k: usize, off: &[f32]) {
    use exr::meta::attribute::{AttributeValue, Text};
    use exr::prelude::*;
    let plane = |c: usize| FlatSamples::F32((0..i * k).map(|p| off[p * 3 + c]).collect());
    let list: SmallVec<[AnyChannel<FlatSamples>; 4]> =
        ["R", "G", "B"].iter().enumerate().map(|(c, n)| AnyChannel::new(*n, plane(c))).collect();
    let mut attrs = LayerAttributes::default();
    attrs.other.insert(Text::from("vat.vertexCount"), AttributeValue::I32(i as i32));
    attrs.other.insert(Text::from("vat.frameCount"), AttributeValue::I32(k as i32));
    let enc = Encoding {
        compression: Compression::ZIP16,
        blocks: Blocks::ScanLines,
        line_order: LineOrder::Increasing,
    };
    let img = Image::from_layer(Layer::new((i, k), attrs, enc, AnyChannels::sort(list)));
    img.write().to_file(path).unwrap();
}

#[test]
fn poses_csv_with_a_missing_column_names_the_file() {
    let (_t, dir, _) = written(4);
    let csv = std::fs::read_to_string(dir.join("poses.csv")).unwrap();
    let cut: Vec<String> =
        csv.lines().map(|l| l.split(',').take(2).collect::<Vec<_>>().join(",")).collect();
    std::fs::write(dir.join("poses.csv"), cut.join("\n") + "\n").unwrap();
    let e = err_of(&dir);
    assert!(e.contains("poses.csv") && (e.contains("sha256") || e.contains("bytes")), "{e}");
    rehash(&dir, "poses.csv");
    let e = err_of(&dir);
    assert!(e.contains("poses.csv") && e.contains("header") && e.contains("knee.rotateX"), "{e}");
}

#[test]
fn manifest_whose_counts_disagree_names_the_field() {
    let cases: &[(&str, &str, i64)] = &[
        ("vertices", "counts.vertices", 1),
        ("triangles", "counts.triangles", -1),
        ("examples", "counts.examples", 1),
        ("dofs", "counts.dofs", 1),
        ("joints", "counts.joints", 1),
    ];
    for &(key, field, delta) in cases {
        let (_t, dir, _) = written(4);
        let mpath = dir.join("dataset.json");
        let mut m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&mpath).unwrap()).unwrap();
        let v = m["counts"][key].as_i64().unwrap() + delta;
        m["counts"][key] = v.into();
        std::fs::write(&mpath, serde_json::to_vec_pretty(&m).unwrap()).unwrap();
        let e = err_of(&dir);
        assert!(e.contains("dataset.json") && e.contains(field), "{key}: {e}");
    }
    // Unknown fields, a wrong schema and broken JSON are errors too.
    let (_t, dir, _) = written(2);
    let mpath = dir.join("dataset.json");
    let text = std::fs::read_to_string(&mpath).unwrap();
    std::fs::write(&mpath, text.replace("\"up_axis\"", "\"surprise\": 1, \"up_axis\"")).unwrap();
    assert!(err_of(&dir).contains("surprise"));
    std::fs::write(&mpath, text.replace("helperbones.dataset", "other")).unwrap();
    assert!(err_of(&dir).contains("schema"));
    std::fs::write(&mpath, &text[..text.len() / 2]).unwrap();
    assert!(err_of(&dir).contains("dataset.json"));
    std::fs::remove_file(&mpath).unwrap();
    assert!(err_of(&dir).contains("dataset.json"));
}

#[test]
fn damaged_bind_glb_names_the_file() {
    let (_t, dir, _) = written(2);
    let p = dir.join("bind.glb");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() - 8]).unwrap();
    rehash(&dir, "bind.glb");
    let e = err_of(&dir);
    assert!(e.contains("bind.glb"), "{e}");
}

#[test]
fn writer_refuses_bad_input_and_foreign_directories() {
    let tmp = tempfile::tempdir().unwrap();
    let mut ds = small_dataset(3);
    ds.offsets[4] = f32::NAN;
    let dir = tmp.path().join("ds");
    assert!(write_dataset(&dir, &ds).is_err());
    assert!(!dir.exists());
    let ds = small_dataset(3);
    let foreign = tmp.path().join("mine");
    std::fs::create_dir(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), "keep me").unwrap();
    assert!(write_dataset(&foreign, &ds).is_err());
    assert!(foreign.join("notes.txt").exists());
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 1);
}

#[test]
fn flipped_bytes_anywhere_never_panic() {
    let (_t, dir, ds) = written(3);
    for file in ["shapes.exr", "bind.glb", "poses.csv", "dataset.json"] {
        let p = dir.join(file);
        let orig = std::fs::read(&p).unwrap();
        let n = orig.len();
        let step = (n / 60).max(1);
        let mut errors = 0;
        for at in (0..n).step_by(step) {
            let mut b = orig.clone();
            b[at] ^= 0x5a;
            std::fs::write(&p, &b).unwrap();
            if file != "dataset.json" {
                rehash(&dir, file);
            }
            let r = std::panic::catch_unwind(|| read_dataset(&dir));
            match r {
                Err(_) => panic!("{file}: byte {at} flipped: read_dataset panicked"),
                Ok(Err(e)) => {
                    errors += 1;
                    assert!(
                        e.to_string().contains(file) || e.to_string().contains("dataset.json"),
                        "{file} byte {at}: {e}"
                    )
                }
                // A byte of an EXR attribute's text or of JSON whitespace may change nothing
                // that the dataset holds; the point here is that nothing panics.
                Ok(Ok(_)) => {}
            }
        }
        assert!(errors > 0, "{file}: no flipped byte was detected");
        std::fs::write(&p, &orig).unwrap();
        if file != "dataset.json" {
            rehash(&dir, file);
        }
    }
    assert_eq!(read_dataset(&dir).unwrap(), ds);
}

/// Writes and reads a dataset of the DragonLeg's size (6,750 examples x 663 vertices) and
/// prints the times and sizes.
#[test]
#[ignore = "slow: 6,750-example dataset round trip (run in release)"]
fn full_grid_dataset_round_trip_figures() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("big");
    let mut ds = small_dataset(1);
    // Grow the bind mesh to ~663 vertices: a denser cylinder.
    ds.bind = cylinder(17, 39);
    let (k, i) = (6750, ds.bind.vertex_count());
    let d = ds.dof_count();
    ds.poses = (0..k * d).map(|x| (x as f64 * 0.001).sin()).collect();
    ds.offsets = (0..k * i * 3).map(|x| (x as f32 * 0.0137).sin() * 0.01).collect();
    ds.roles =
        (0..k).map(|x| if x % 10 == 0 { rig::Role::Test } else { rig::Role::Train }).collect();
    ds.status = vec![rig::ExampleStatus::default(); k];
    let t0 = std::time::Instant::now();
    write_dataset(&dir, &ds).unwrap();
    let tw = t0.elapsed();
    let t1 = std::time::Instant::now();
    let back = read_dataset(&dir).unwrap();
    let tr = t1.elapsed();
    assert_eq!(back, ds);
    let size = std::fs::metadata(dir.join("shapes.exr")).unwrap().len();
    println!(
        "{k} examples x {i} vertices: write {:.2} s, read {:.2} s, shapes.exr {:.1} MB",
        tw.as_secs_f64(),
        tr.as_secs_f64(),
        size as f64 / 1e6
    );
}
