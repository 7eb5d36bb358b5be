//! Synthetic datasets for tests and benchmarks: a tube skinned by LBS to a 3-joint, 5-DOF
//! chain (hip X/Y/Z, knee X, ankle X), optionally with one known rigid helper and a
//! pose-dependent bulge that no rigid bone reproduces; the helper can scale with the knee
//! ([`SyntheticSpec::helper_scale`]), which no rigid helper reproduces. Sizes: [`SyntheticSpec::small`],
//! [`SyntheticSpec::dragon_leg`] (663 vertices, 6,750 examples) and
//! [`SyntheticSpec::miranda`] (14,470 vertices, 20,000 examples).
use crate::data::{FitData, Sample};
use nalgebra::{Isometry3, Similarity3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use rig::{Channel, Dataset, Dof, ExampleStatus, Mesh, Provenance, Role, Skeleton, SparseWeights};

/// What to make.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticSpec {
    /// Rings of the tube along Y. `I = rings * segments`.
    pub rings: usize,
    /// Vertices per ring.
    pub segments: usize,
    /// `K`.
    pub examples: usize,
    /// Tube length (the mesh height), metres.
    pub height: f64,
    /// Tube radius, metres.
    pub radius: f64,
    /// Add one known rigid helper in front of the knee: weight 1 within half its radius (a
    /// rigid patch, like a knee cap), falling linearly to 0 at its radius.
    pub helper: bool,
    /// The known helper's uniform scale per radian of knee flexion: `s = exp(helper_scale *
    /// theta_knee)` about the helper's joint (a similarity helper; 0 keeps it rigid).
    pub helper_scale: f64,
    /// Pose-dependent radial bulge at the knee, as a fraction of the radius per radian.
    pub bulge: f64,
    /// Seed of the pose sampling (uniform within the DOF limits, one stream per example).
    pub seed: u64,
}

impl SyntheticSpec {
    /// 96 vertices, 40 examples: for unit tests.
    pub fn small() -> Self {
        SyntheticSpec {
            rings: 12,
            segments: 8,
            examples: 40,
            height: 2.0,
            radius: 0.15,
            helper: false,
            helper_scale: 0.0,
            bulge: 0.0,
            seed: 7,
        }
    }
    /// DragonLeg size: 663 vertices (39 x 17), 6,750 examples, 5 DOFs, with a bulge.
    pub fn dragon_leg() -> Self {
        SyntheticSpec {
            rings: 39,
            segments: 17,
            examples: 6750,
            height: 2.0,
            radius: 0.15,
            helper: false,
            helper_scale: 0.0,
            bulge: 0.25,
            seed: 1,
        }
    }
    /// Miranda size: 14,470 vertices (1,447 x 10), 20,000 examples, 5 DOFs, with a bulge.
    pub fn miranda() -> Self {
        SyntheticSpec {
            rings: 1447,
            segments: 10,
            examples: 20000,
            height: 1.7,
            radius: 0.06,
            helper: false,
            helper_scale: 0.0,
            bulge: 0.25,
            seed: 2,
        }
    }
}

/// A synthetic dataset with its ground truth.
#[derive(Clone, Debug)]
pub struct Synthetic<S: Sample> {
    pub bind: Mesh,
    pub skeleton: Skeleton,
    /// `(K, D)` radians.
    pub poses: Vec<f64>,
    /// `(K, I, 3)` offsets `v_ik - u_i`.
    pub offsets: Vec<S>,
    /// True weights over `J` primaries (+ the helper as bone `J`).
    pub weights: SparseWeights,
    /// The known helper's rest transform and its rest-to-pose transform per example `(K,)`.
    /// With `helper_scale`, the isometry parts: the rest-to-pose transform is
    /// `u -> S_k (s_k u)` with `s_k = helper_scales[k]`.
    pub helper: Option<(Isometry3<f64>, Vec<Isometry3<f64>>)>,
    /// The known helper's scale per example `(K,)` (nalgebra's `Similarity3` convention with
    /// `helper`); empty unless `helper` and `helper_scale != 0`.
    pub helper_scales: Vec<f64>,
}

impl<S: Sample> Synthetic<S> {
    /// All examples as fit data.
    pub fn fit_data(&self) -> FitData<'_, S> {
        FitData::new(
            &self.bind,
            &self.skeleton,
            &self.poses,
            &self.offsets,
            (0..self.poses.len() / 5).collect(),
        )
        .expect("synthetic data is valid")
    }
}

impl Synthetic<f32> {
    /// As a [`rig::Dataset`], every example `Train`.
    pub fn into_dataset(self) -> Dataset {
        let k = self.poses.len() / 5;
        Dataset {
            bind: self.bind,
            skeleton: self.skeleton,
            poses: self.poses,
            offsets: self.offsets,
            roles: vec![Role::Train; k],
            status: vec![ExampleStatus::default(); k],
            provenance: Provenance::default(),
            sequence: None,
        }
    }
}

/// The 3-joint chain: hip at the top of the tube, knee at 0.55 h, ankle at 0.1 h.
pub fn leg_skeleton(height: f64) -> Skeleton {
    Skeleton::chain(
        &[
            ("hip", [0.0, height, 0.0]),
            ("knee", [0.0, -0.45 * height, 0.0]),
            ("ankle", [0.0, -0.45 * height, 0.0]),
        ],
        vec![
            Dof { joint: 0, channel: Channel::RotateX, lower: -1.2, upper: 0.6 },
            Dof { joint: 0, channel: Channel::RotateY, lower: -0.5, upper: 0.5 },
            Dof { joint: 0, channel: Channel::RotateZ, lower: -0.6, upper: 0.6 },
            Dof { joint: 1, channel: Channel::RotateX, lower: 0.0, upper: 2.0 },
            Dof { joint: 2, channel: Channel::RotateX, lower: -0.6, upper: 0.6 },
        ],
    )
}

/// Makes the dataset of `spec`, storing offsets as `S`.
pub fn make<S: Sample>(spec: &SyntheticSpec) -> Synthetic<S> {
    let (nr, ns, h, r) = (spec.rings, spec.segments, spec.height, spec.radius);
    let mut positions = Vec::with_capacity(nr * ns);
    for a in 0..nr {
        let y = h * (1.0 - a as f64 / (nr - 1).max(1) as f64);
        for s in 0..ns {
            let phi = std::f64::consts::TAU * s as f64 / ns as f64;
            positions.push(Vector3::new(r * phi.sin(), y, r * phi.cos()));
        }
    }
    let mut triangles = Vec::new();
    for a in 0..nr.saturating_sub(1) {
        for s in 0..ns {
            let p = (a * ns + s) as u32;
            let q = (a * ns + (s + 1) % ns) as u32;
            let p2 = p + ns as u32;
            let q2 = q + ns as u32;
            triangles.push([p, p2, q]);
            triangles.push([q, p2, q2]);
        }
    }
    let bind = Mesh { positions, triangles };
    let skeleton = leg_skeleton(h);
    let jn = skeleton.joint_count();
    let iv = bind.vertex_count();
    // True primary weights: linear blends over +-0.08 h around the knee and the ankle.
    let (yk, ya, bw) = (0.55 * h, 0.1 * h, 0.08 * h);
    let helper_centre = Vector3::new(0.0, yk + 0.1 * h, r);
    let helper_radius = 0.25 * h;
    let kslots = 3;
    let mut wb = vec![0u32; iv * kslots];
    let mut ww = vec![0.0; iv * kslots];
    let mut dense = vec![[0.0f64; 4]; iv];
    for (i, u) in bind.positions.iter().enumerate() {
        let y = u.y;
        let mut w = [0.0; 4];
        let blend = |y: f64, at: f64| ((y - at) / (2.0 * bw) + 0.5).clamp(0.0, 1.0);
        let a_up = blend(y, yk); // 1 above the knee band: hip
        let b_up = blend(y, ya); // 1 above the ankle band
        w[0] = a_up;
        w[1] = (1.0 - a_up) * b_up;
        w[2] = (1.0 - a_up) * (1.0 - b_up);
        if spec.helper {
            let d = (u - helper_centre).norm() / helper_radius;
            if d < 1.0 {
                let wh = ((1.0 - d) / 0.5).min(1.0);
                for x in w.iter_mut().take(3) {
                    *x *= 1.0 - wh;
                }
                w[3] = wh;
            }
        }
        dense[i] = w;
        let mut order: Vec<usize> = (0..4).filter(|&j| w[j] > 0.0).collect();
        order.sort_by(|&a, &b| w[b].partial_cmp(&w[a]).unwrap().then(a.cmp(&b)));
        let sum: f64 = order.iter().map(|&j| w[j]).sum();
        for (s, &j) in order.iter().enumerate().take(kslots) {
            wb[i * kslots + s] = j as u32;
            ww[i * kslots + s] = w[j] / sum;
        }
        dense[i] = [0.0; 4];
        for s in 0..kslots {
            dense[i][wb[i * kslots + s] as usize] += ww[i * kslots + s];
        }
    }
    let weights = SparseWeights { influences: kslots, bones: wb, weights: ww };
    // Poses.
    let d = skeleton.dof_count();
    let mut poses = vec![0.0; spec.examples * d];
    for (k, p) in poses.chunks_mut(d).enumerate() {
        let mut rng =
            ChaCha8Rng::seed_from_u64(spec.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ k as u64);
        for (x, dof) in p.iter_mut().zip(&skeleton.dofs) {
            *x = dof.lower + (dof.upper - dof.lower) * rng.random::<f64>();
        }
    }
    let rest_inv: Vec<_> = skeleton.rest_world_transforms().iter().map(|t| t.inverse()).collect();
    let helper_rest =
        Isometry3::from_parts(Translation3::from(helper_centre), UnitQuaternion::identity());
    let scaled = spec.helper && spec.helper_scale != 0.0;
    let helper_of = |pose: &[f64], s_hip: &Isometry3<f64>| -> Similarity3<f64> {
        let knee = pose[3];
        let local = Isometry3::from_parts(
            Translation3::new(0.0, -0.02 * h * knee, 0.04 * h * knee),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.4 * knee)
                * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.1 * pose[1]),
        );
        if scaled {
            let s = (spec.helper_scale * knee).exp();
            Similarity3::from_isometry(s_hip * helper_rest * local, s) * helper_rest.inverse()
        } else {
            Similarity3::from_isometry(s_hip * helper_rest * local * helper_rest.inverse(), 1.0)
        }
    };
    let mut offsets = vec![S::from_f64(0.0); spec.examples * iv * 3];
    let bulge = spec.bulge;
    offsets.par_chunks_mut(iv * 3).enumerate().for_each(|(k, out)| {
        let pose = &poses[k * d..(k + 1) * d];
        let mut s = vec![Isometry3::identity(); jn];
        skeleton.skinning_transforms(pose, &rest_inv, &mut s).expect("pose length");
        let sh = if spec.helper { Some(helper_of(pose, &s[0])) } else { None };
        for (i, u) in bind.positions.iter().enumerate() {
            let w = &dense[i];
            let mut p = Vector3::zeros();
            let mut uu = *u;
            if bulge != 0.0 {
                let g = (-((u.y - yk) / (0.1 * h)).powi(2)).exp();
                let radial = Vector3::new(u.x, 0.0, u.z);
                uu += radial * (bulge * pose[3] * g);
            }
            for j in 0..jn {
                if w[j] != 0.0 {
                    p += w[j] * (s[j] * nalgebra::Point3::from(uu)).coords;
                }
            }
            if let Some(sh) = &sh {
                if w[3] != 0.0 {
                    p += w[3] * (sh * nalgebra::Point3::from(uu)).coords;
                }
            }
            let o = p - u;
            out[i * 3] = S::from_f64(o.x);
            out[i * 3 + 1] = S::from_f64(o.y);
            out[i * 3 + 2] = S::from_f64(o.z);
        }
    });
    let mut helper_scales = Vec::new();
    let helper = if spec.helper {
        let list = (0..spec.examples)
            .map(|k| {
                let pose = &poses[k * d..(k + 1) * d];
                let s = skeleton.skinning_transforms_vec(pose).expect("pose length");
                let sim = helper_of(pose, &s[0]);
                if scaled {
                    helper_scales.push(sim.scaling());
                }
                sim.isometry
            })
            .collect();
        Some((helper_rest, list))
    } else {
        None
    };
    Synthetic { bind, skeleton, poses, offsets, weights, helper, helper_scales }
}
