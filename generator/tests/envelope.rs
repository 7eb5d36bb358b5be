//! A production-like mesh through the simulation envelope (issue #15): the DragonLeg with its
//! toe cap cut off (an open boundary), a second shell floating inside the thigh and a seam
//! split down its side generates, and its seam vertices stay together in every example.
use generator::asset::{build_asset, from_skinned};
use generator::config::GeneratorConfig;
use generator::embed::embed;
use generator::generate::{assemble, plan, prepare_asset, solve_chunks};
use nalgebra::Vector3;
use rig::Mesh;
use std::sync::Mutex;

fn coarse() -> GeneratorConfig {
    let mut cfg = GeneratorConfig::default();
    cfg.surface.rings = 19;
    cfg.surface.ring_vertices = 12;
    cfg.meshing.bone_point_spacing = 0.08;
    cfg.sampling.validation_fraction = 0.0;
    cfg.sampling.test_fraction = 0.0;
    cfg.sampling.chunk = 3;
    cfg.muscles.clear();
    cfg
}

/// The coarse DragonLeg's surface, cut, with an extra shell and a split seam; also the pairs
/// of vertices split along the seam.
fn broken_leg(cfg: &GeneratorConfig) -> (Mesh, Vec<(u32, u32)>) {
    let a = build_asset(cfg).unwrap();
    let (rings, m) = (cfg.surface.rings, cfg.surface.ring_vertices);
    let mut mesh = a.surface.clone();
    let top = (rings * m) as u32;
    let bottom = top + 1;
    assert_eq!(mesh.positions.len(), rings * m + 2);
    // Cut off the toe cap: its centre vertex and its fan go.
    mesh.triangles.retain(|t| !t.contains(&bottom));
    mesh.positions.pop();
    // Split the seam between columns m-1 and 0: triangles touching column m-1 take copies of
    // the column-0 vertices.
    let col = |v: u32| (v < top).then_some(v as usize % m);
    let mut pairs = Vec::new();
    let mut copy = std::collections::HashMap::new();
    for t in &mut mesh.triangles {
        if !t.iter().any(|&v| col(v) == Some(m - 1)) {
            continue;
        }
        for v in t.iter_mut() {
            if col(*v) == Some(0) {
                let p = mesh.positions[*v as usize];
                let orig = *v;
                *v = *copy.entry(orig).or_insert_with(|| {
                    mesh.positions.push(p);
                    let c = (mesh.positions.len() - 1) as u32;
                    pairs.push((orig, c));
                    c
                });
            }
        }
    }
    assert_eq!(pairs.len(), rings);
    // A floating shell inside the thigh: an octahedron of 3 cm around a point a third of the
    // way down the hip-knee segment, 6 cm off the axis.
    let w = a.skeleton.rest_world_transforms();
    let (hip, knee) = (w[1].translation.vector, w[2].translation.vector);
    let c = hip + (knee - hip) / 3.0 + Vector3::new(0.0, 0.0, 0.06);
    let base = mesh.positions.len() as u32;
    for d in [Vector3::x(), -Vector3::x(), Vector3::y(), -Vector3::y(), Vector3::z(), -Vector3::z()]
    {
        mesh.positions.push(c + d * 0.03);
    }
    for (i, j, k) in
        [(0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4), (2, 0, 5), (1, 2, 5), (3, 1, 5), (0, 3, 5)]
    {
        mesh.triangles.push([base + i, base + j, base + k]);
    }
    (mesh, pairs)
}

#[test]
fn open_multi_shell_split_mesh_generates_and_its_seams_stay_together() {
    let mut cfg = coarse();
    cfg.envelope.cell = 0.04;
    let (mesh, pairs) = broken_leg(&cfg);
    assert!(mesh.check_closed_manifold().is_err(), "the broken leg is not watertight");
    let sk = build_asset(&cfg).unwrap().skeleton;
    let asset = from_skinned(&mesh, &sk, &cfg, "broken-leg").unwrap();
    let sim = asset.simulation.as_ref().expect("an envelope");
    sim.check_closed_manifold().unwrap();
    assert_eq!(sim.components().1, 1);
    assert!(sim.volume() > 0.0);
    // The split seam is welded: one render vertex for each pair.
    assert_eq!(asset.surface.vertex_count(), mesh.vertex_count() - pairs.len());
    // Automatic muscles: a pair across each joint with a DOF (hip, knee, ankle).
    assert_eq!(
        asset.muscles.len(),
        6,
        "{:?}",
        asset.muscles.iter().map(|m| &m.name).collect::<Vec<_>>()
    );
    let prep = prepare_asset(asset, &cfg).unwrap();
    let emb = prep.embedding.as_ref().expect("embedded");
    let mean = emb.distance.iter().sum::<f64>() / emb.len() as f64;
    eprintln!(
        "broken DragonLeg: envelope {} vertices, {} tets; embedding distance max {:.3e} m, mean {:.3e} m",
        prep.asset.simulation_surface().vertex_count(),
        prep.model.tets.len(),
        emb.max_distance(),
        mean
    );
    // The envelope is the input dilated by a cell: the render vertices (the open boundary and
    // the floating shell too) lie inside its tets, up to the grid's chords.
    assert!(emb.max_distance() < 0.5 * cfg.envelope.cell, "{}", emb.max_distance());
    // Coincident input vertices embed identically (the same tet, the same weights), so even
    // unwelded they would move together.
    let e2 = embed(&prep.model.rest, &prep.model.tets, &mesh.positions);
    for &(a, b) in &pairs {
        assert_eq!(e2.tet[a as usize], e2.tet[b as usize]);
        assert_eq!(e2.weights[a as usize], e2.weights[b as usize]);
    }
    let p = plan(&cfg, &prep.asset.skeleton, Some(6)).unwrap();
    let results = Mutex::new(vec![Vec::new(); p.chunks.len()]);
    let which: Vec<usize> = (0..p.chunks.len()).collect();
    solve_chunks(&prep, &cfg, &p, &which, &|_| {}, &|c, r| {
        results.lock().unwrap()[c] = r;
        Ok::<(), ()>(())
    })
    .unwrap();
    let ds = assemble(&prep, &cfg, p, results.into_inner().unwrap());
    assert_eq!(ds.example_count(), 6);
    assert!(ds.status.iter().all(|s| s.converged), "{:?}", ds.status);
    assert!(ds.offsets.iter().all(|v| v.is_finite()));
    let max = ds.offsets.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(max > 0.05, "the poses must move the leg: {max}");
    // Every input vertex, found in the dataset by its position: the two sides of the seam are
    // at the same place (to 1e-9 m) in every example.
    let index: std::collections::HashMap<_, _> = ds
        .bind
        .positions
        .iter()
        .enumerate()
        .map(|(i, q)| (rig::mesh::position_key(q), i))
        .collect();
    let n = ds.vertex_count();
    for k in 0..ds.example_count() {
        let at = |v: u32| {
            let p = mesh.positions[v as usize];
            let i = index[&rig::mesh::position_key(&p)];
            let o = &ds.offsets[(k * n + i) * 3..(k * n + i) * 3 + 3];
            p + Vector3::new(o[0] as f64, o[1] as f64, o[2] as f64)
        };
        for &(a, b) in &pairs {
            let d = (at(a) - at(b)).norm();
            assert!(d <= 1e-9, "example {k}: seam vertices {a} and {b} are {d} m apart");
        }
    }
}
