//! Diagnostic: which elements invert, in which poses. Solves every training pose of the
//! config whose DOF `D` is at its upper limit (`Dl`: its lower limit; `all`: every pose), each
//! from the bind pose in 15-degree continuation steps, and prints per inverted element its
//! region, its nodes pinned to which bones, its rest quality and how many of its nodes are on
//! the surface. Every STRIDE-th such pose (default 7):
//!   cargo run --release -p generator@0.1.0 --example inverted -- [CONFIG.toml] [D|Dl|all] [STRIDE]
use generator::fem::element::deformation_gradient;
use generator::fem::solve::{solve_pose, SolveSettings, Workspace};
use generator::muscles::rest_shape_inverses;
use generator::GeneratorConfig;
use nalgebra::{Isometry3, Matrix3, Vector3};
use std::collections::BTreeMap;

fn quality(x: &[Vector3<f64>; 4]) -> f64 {
    // 6 sqrt(2) V / l_rms^3: 1 for the regular tet.
    let v = (x[1] - x[0]).dot(&(x[2] - x[0]).cross(&(x[3] - x[0]))) / 6.0;
    let mut s = 0.0;
    for a in 0..4 {
        for b in a + 1..4 {
            s += (x[a] - x[b]).norm_squared();
        }
    }
    let l = (s / 6.0).sqrt();
    6.0 * 2f64.sqrt() * v / l.powi(3)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let cfg: GeneratorConfig = match args.get(1) {
        Some(p) if p != "-" => toml::from_str(&std::fs::read_to_string(p).unwrap()).unwrap(),
        _ => GeneratorConfig::default(),
    };
    // DOF index (its upper limit), `INDEXl` (its lower limit) or `all`.
    let dof_arg = args.get(2).cloned().unwrap_or_else(|| "3".into());
    let all = dof_arg == "all";
    let lower = dof_arg.ends_with('l');
    let dof: usize = if all { 0 } else { dof_arg.trim_end_matches('l').parse().unwrap() };
    let stride: usize = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(7);
    let prep = generator::generate::prepare(&cfg).unwrap();
    let model = &prep.model;
    let sk = &prep.asset.skeleton;
    let plan = generator::generate::plan(&cfg, sk, None).unwrap();
    let d = sk.dof_count();
    let limit = if lower { sk.dofs[dof].lower } else { sk.dofs[dof].upper };
    let rest_inv: Vec<Isometry3<f64>> =
        sk.rest_world_transforms().iter().map(|t| t.inverse()).collect();
    let mut bones = vec![Isometry3::identity(); sk.joint_count()];
    let mut a_inv = vec![Matrix3::identity(); prep.asset.muscles.len()];
    let mut ws = Workspace::new(model);
    let names: Vec<String> = sk.joints.iter().map(|j| j.name.clone()).collect();
    eprintln!(
        "nodes {} free {} tets {} surface {}",
        model.node_count(),
        model.free_count,
        model.tets.len(),
        model.surface_count
    );
    let mut per_elem: BTreeMap<usize, usize> = BTreeMap::new();
    let (mut solved, mut bad) = (0, 0);
    let poses: Vec<usize> = (0..plan.roles.len())
        .filter(|&k| all || (plan.poses[k * d + dof] - limit).abs() < 1e-9)
        .step_by(stride)
        .collect();
    for &k in &poses {
        let target = &plan.poses[k * d..(k + 1) * d];
        ws.reset(model);
        let span = target.iter().map(|v| v.abs()).fold(0.0, f64::max);
        let steps = ((span / 15f64.to_radians()).ceil() as usize).max(1);
        let mut st = None;
        for s in 1..=steps {
            let t = s as f64 / steps as f64;
            let pose: Vec<f64> = target.iter().map(|v| v * t).collect();
            sk.skinning_transforms(&pose, &rest_inv, &mut bones).unwrap();
            rest_shape_inverses(&prep.asset.muscles, &bones, &cfg.materials, &mut a_inv);
            let tol = if s == steps { cfg.solver.tolerance } else { 1e-3 };
            let set = SolveSettings { tolerance: tol, max_iterations: 60, newton: false };
            st = Some(solve_pose(model, &mut ws, &bones, &a_inv, set));
        }
        let st = st.unwrap();
        solved += 1;
        if st.inverted == 0 {
            continue;
        }
        bad += 1;
        let deg: Vec<String> = target.iter().map(|v| format!("{:.0}", v.to_degrees())).collect();
        println!(
            "pose {k} [{}] conv {} it {} inverted {}",
            deg.join(","),
            st.converged,
            st.iterations,
            st.inverted
        );
        for (e, t) in model.tets.iter().enumerate() {
            let xe = t.map(|v| ws.x[v as usize]);
            // gradients without muscle: the sign of det is that of the deformed volume
            let j = deformation_gradient(&model.elements[e].g, &xe).determinant();
            if j > 0.0 {
                continue;
            }
            *per_elem.entry(e).or_default() += 1;
            let pins: Vec<String> = t
                .iter()
                .map(|&v| match model.fixed_joint[v as usize] {
                    Some(jn) => names[jn as usize].clone(),
                    None => "-".into(),
                })
                .collect();
            let surf = t.iter().filter(|&&v| (v as usize) < model.surface_count).count();
            let rx = t.map(|v| model.rest[v as usize]);
            let c = (rx[0] + rx[1] + rx[2] + rx[3]) / 4.0;
            let dist: Vec<String> = prep
                .asset
                .capsules
                .iter()
                .map(|cap| format!("{}:{:.3}", cap.name, cap.axis_distance(&c) - cap.radius))
                .collect();
            println!(
                "  tet {e} {:?} J {j:.3} pins [{}] surface nodes {surf} quality {:.3} rest centre ({:.3},{:.3},{:.3}) dist-to-capsules {}",
                model.region[e],
                pins.join(","),
                quality(&rx),
                c.x, c.y, c.z,
                dist.join(" ")
            );
        }
    }
    println!("solved {solved} with inversions {bad}; elements {:?}", per_elem);
}
