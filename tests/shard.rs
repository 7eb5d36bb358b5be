//! Beyond one machine: `helperbones generate --shard i/3` three times (as three machines would)
//! and `helperbones merge` give every dataset file byte for byte as one uninterrupted run; merge
//! refuses shards that do not belong together (another run, a duplicate, a missing shard, a
//! missing or corrupt chunk), naming the folder or the chunk, and writes nothing then.
mod common;

use generator::config::GeneratorConfig;
use std::path::{Path, PathBuf};

const FILES: [&str; 4] = ["dataset.json", "bind.glb", "poses.csv", "shapes.exr"];

/// tests/generate.rs's reduced DragonLeg (28 poses), in chunks of 2: 14 chunks.
fn reduced() -> GeneratorConfig {
    common::reduced_dragonleg(2)
}

fn write_config(path: &Path, cfg: &GeneratorConfig) -> PathBuf {
    std::fs::write(path, toml::to_string(cfg).unwrap()).unwrap();
    path.to_path_buf()
}

fn helperbones(args: &[&str]) -> (bool, String, String) {
    let o = common::bin().args(args).output().unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn generate(config: &Path, out: &Path, extra: &[&str]) -> String {
    let mut args = vec!["generate", "--quiet", "--config", s(config), "--out", s(out)];
    args.extend_from_slice(extra);
    let (ok, stdout, stderr) = helperbones(&args);
    assert!(ok, "{stderr}");
    stdout
}

#[test]
fn three_shards_merge_to_the_bytes_of_one_machine() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_config(&tmp.path().join("config.toml"), &reduced());
    let single = tmp.path().join("single");
    generate(&cfg, &single, &["--threads", "2"]);
    // Three "machines" with different thread counts.
    let shards: Vec<PathBuf> = (0..3).map(|i| tmp.path().join(format!("shard{i}"))).collect();
    for (i, dir) in shards.iter().enumerate() {
        let spec = format!("{i}/3");
        let threads = ["1", "2", "1"][i];
        let stdout = generate(&cfg, dir, &["--shard", &spec, "--threads", threads]);
        // Chunk c is shard c % 3's: 5, 5 and 4 of the 14 chunks.
        let mine = [5, 5, 4][i];
        assert!(
            stdout.contains(&format!("chunks: total {mine}, loaded 0, solved {mine}")),
            "{stdout}"
        );
        let files: Vec<usize> =
            rig::io::chunks::list_chunks(dir).unwrap().into_iter().map(|(c, _)| c).collect();
        assert_eq!(files, (0..14).filter(|c| c % 3 == i).collect::<Vec<_>>());
        assert!(!tmp.path().join(format!("shard{i}.partial")).exists());
    }
    let merged = tmp.path().join("merged");
    let (ok, stdout, stderr) =
        helperbones(&["merge", s(&shards[2]), s(&shards[0]), s(&shards[1]), "--out", s(&merged)]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("merged 3 shards, 14 chunks, 28 poses"), "{stdout}");
    for f in FILES {
        let a = std::fs::read(single.join(f)).unwrap();
        let b = std::fs::read(merged.join(f)).unwrap();
        assert!(a == b, "{f}: merged shards differ from the single-machine run");
    }
    assert_eq!(
        rig::io::dataset_dir::read_dataset(&merged).unwrap(),
        rig::io::dataset_dir::read_dataset(&single).unwrap()
    );

    let refused = |args: &[&str], needles: &[&str]| {
        let bad = tmp.path().join("bad");
        let mut a = vec!["merge"];
        a.extend_from_slice(args);
        a.extend_from_slice(&["--out", s(&bad)]);
        let (ok, _, stderr) = helperbones(&a);
        assert!(!ok, "merge {args:?} succeeded");
        for n in needles {
            assert!(stderr.contains(n), "merge {args:?}: `{n}` not in: {stderr}");
        }
        assert!(!bad.exists(), "merge {args:?} left an output");
    };
    // A missing shard, a duplicate.
    refused(&[s(&shards[0]), s(&shards[1])], &["shard 2/3 is missing", "chunk 2"]);
    refused(&[s(&shards[0]), s(&shards[1]), s(&shards[1])], &["both shard 1/3", "disjoint"]);
    // A shard of another run (other seed for the held-out poses).
    let mut other = reduced();
    other.sampling.holdout_seed += 1;
    let other_cfg = write_config(&tmp.path().join("other.toml"), &other);
    let foreign = tmp.path().join("foreign1");
    generate(&other_cfg, &foreign, &["--shard", "1/3"]);
    refused(
        &[s(&shards[0]), s(&foreign), s(&shards[2])],
        &["foreign1", "not a shard of the same run", "holdout_seed: 8 ("],
    );
    // Shards of another split (n = 2) do not mix with n = 3.
    let half = tmp.path().join("half0");
    generate(&cfg, &half, &["--shard", "0/2"]);
    refused(&[s(&shards[0]), s(&half)], &["half0", "of 2 shards"]);
    // A chunk deleted from a shard, then a corrupt one.
    let c4 = shards[1].join("chunk-000004.bin");
    let good = std::fs::read(&c4).unwrap();
    std::fs::remove_file(&c4).unwrap();
    refused(
        &[s(&shards[0]), s(&shards[1]), s(&shards[2])],
        &["shard1", "chunk 4 (chunk-000004.bin) is missing", "--shard 1/3"],
    );
    let mut bad = good.clone();
    bad[good.len() / 2] ^= 0x40;
    std::fs::write(&c4, &bad).unwrap();
    refused(
        &[s(&shards[0]), s(&shards[1]), s(&shards[2])],
        &["chunk-000004.bin", "checksum", "--shard 1/3"],
    );
    // Rerunning shard 1 recomputes just that chunk, and the merge is whole again.
    let stdout = generate(&cfg, &shards[1], &["--shard", "1/3"]);
    assert!(stdout.contains("chunks: total 5, loaded 4, solved 1, recomputed 1"), "{stdout}");
    assert_eq!(std::fs::read(&c4).unwrap(), good, "recomputed chunk differs");
    let again = tmp.path().join("again");
    let (ok, _, stderr) =
        helperbones(&["merge", s(&shards[0]), s(&shards[1]), s(&shards[2]), "--out", s(&again)]);
    assert!(ok, "{stderr}");
    for f in FILES {
        assert!(
            std::fs::read(single.join(f)).unwrap() == std::fs::read(again.join(f)).unwrap(),
            "{f}"
        );
    }
}
