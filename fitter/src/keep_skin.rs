//! Keeping the artist's skin (`fit --keep-skin`, issue #17 item 4): the artist's weights from
//! a skinned glTF, mapped onto a dataset's bind mesh and skeleton ([`map_artist_skin`]), and
//! what the fit did with them ([`KeepSkinReport`]). The fit itself is
//! [`crate::fit_helpers_keep_skin`]; the rule for the helpers' weights is
//! [`crate::weights::FixedSkin`]'s.
//!
//! The mapping (no I/O: the caller reads the glTF with `rig::io::gltf::read_skinned` and names
//! the file in errors):
//! - joints by name: each joint of the glTF's skin that weights some vertex must be a joint of
//!   the dataset's skeleton with the same name (joints with no weight are ignored);
//! - vertices by order when the glTF's mesh has the dataset's vertex count and bit-identical
//!   positions (a dataset assembled from that glTF by `helperbones dataset`), else by
//!   bit-identical position ([`rig::dress::map_to_bind`]: the dataset's bind mesh is the
//!   glTF's mesh welded, as `generate --mesh` makes it), a bind vertex taking the weights of its
//!   first source vertex in file order;
//! - the weights as the reader gives them (`f64`, each vertex renormalised to sum 1), which is
//!   what "bit-identical" refers to.
use crate::config::FitConfig;
use crate::report::ExactError;
use crate::weights::FixedSkin;
use crate::FitError;
use rig::io::gltf::skinned::SkinnedMesh;
use rig::{Mesh, Skeleton, SparseWeights};
use serde::{Deserialize, Serialize};

/// How the glTF's vertices were matched to the dataset's bind vertices.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VertexMapping {
    /// Same count, bit-identical positions: vertex `i` is vertex `i`.
    Order,
    /// The dataset's bind mesh is the glTF's mesh welded: matched by bit-identical position.
    Position,
}

/// The artist's skin on the dataset's mesh and skeleton.
#[derive(Clone, Debug, PartialEq)]
pub struct ArtistSkin {
    /// The artist's weights over the dataset's `J` joints, shape `(I, K_a)` (`K_a` the glTF's
    /// slots: 4 per `JOINTS_n` set).
    pub weights: SparseWeights,
    /// How the vertices were matched.
    pub mapping: VertexMapping,
    /// Names of the joints that weight some vertex, in the dataset's joint order.
    pub joints: Vec<String>,
}

/// Maps the skin of `source` (a skinned glTF as read) onto the dataset's `bind` mesh and
/// `skeleton` (see the module doc). Errors (`FitError::Input`, `what` = `artist skin`) say
/// what does not match: no skin weights, a weighted joint missing from the skeleton, a mesh
/// that is not the bind mesh.
pub fn map_artist_skin(
    source: &SkinnedMesh,
    bind: &Mesh,
    skeleton: &Skeleton,
) -> Result<ArtistSkin, FitError> {
    let bad = |reason: String| FitError::Input { what: "artist skin", reason };
    let w = source.weights.as_ref().ok_or_else(|| {
        bad("the glTF's mesh has no skin weights (JOINTS_0/WEIGHTS_0): there is no artist's \
             skin to keep"
            .into())
    })?;
    let sv = source.mesh.vertex_count();
    let sj = source.skeleton.joint_count();
    if w.vertex_count() != sv {
        return Err(bad(format!("{} weighted vertices for {sv} mesh vertices", w.vertex_count())));
    }
    // Joints by name.
    let mut used = vec![false; sj];
    for (s, (&j, &x)) in w.bones.iter().zip(&w.weights).enumerate() {
        if x > 0.0 {
            let j = j as usize;
            if j >= sj {
                return Err(bad(format!(
                    "vertex {} is weighted to joint {j}, the skin has {sj}",
                    s / w.influences
                )));
            }
            used[j] = true;
        }
    }
    let mut joint_map = vec![u32::MAX; sj];
    for (j, joint) in source.skeleton.joints.iter().enumerate() {
        if !used[j] {
            continue;
        }
        let d = skeleton.joint_index(&joint.name).ok_or_else(|| {
            let names: Vec<&str> = skeleton.joints.iter().map(|j| j.name.as_str()).collect();
            bad(format!(
                "the skin's joint {:?} weights vertices but is no joint of the dataset's \
                 skeleton (joints: {})",
                joint.name,
                names.join(", ")
            ))
        })?;
        joint_map[j] = d as u32;
    }
    // Vertices by order, else by position.
    let iv = bind.vertex_count();
    let same = sv == iv
        && source.mesh.positions.iter().zip(&bind.positions).all(|(a, b)| {
            a.x.to_bits() == b.x.to_bits()
                && a.y.to_bits() == b.y.to_bits()
                && a.z.to_bits() == b.z.to_bits()
        });
    let (first, mapping) = if same {
        ((0..iv).collect::<Vec<usize>>(), VertexMapping::Order)
    } else {
        let map = rig::dress::map_to_bind(&source.mesh, bind).map_err(|e| {
            bad(format!(
                "its mesh ({sv} vertices) is not the dataset's bind mesh ({iv} vertices), \
                 neither vertex by vertex nor welded by position: {e}"
            ))
        })?;
        let mut first = vec![usize::MAX; iv];
        for (s, &b) in map.bind_vertex.iter().enumerate() {
            let b = b as usize;
            if first[b] == usize::MAX {
                first[b] = s;
            }
        }
        (first, VertexMapping::Position)
    };
    let k = w.influences;
    let mut out =
        SparseWeights { influences: k, bones: vec![0; iv * k], weights: vec![0.0; iv * k] };
    for (i, &s) in first.iter().enumerate() {
        for (slot, (j, x)) in w.vertex(s).enumerate() {
            if x > 0.0 {
                out.bones[i * k + slot] = joint_map[j as usize];
                out.weights[i * k + slot] = x;
            }
        }
    }
    out.validate(iv, skeleton.joint_count(), 1e-6).map_err(|e| bad(e.to_string()))?;
    let mut on = vec![false; skeleton.joint_count()];
    for (&j, &x) in out.bones.iter().zip(&out.weights) {
        if x > 0.0 {
            on[j as usize] = true;
        }
    }
    let joints =
        (0..on.len()).filter(|&j| on[j]).map(|j| skeleton.joints[j].name.clone()).collect();
    Ok(ArtistSkin { weights: out, mapping, joints })
}

/// What a keep-skin fit did (`report.json` `keep_skin`, with the file and the mapping that the
/// caller adds).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeepSkinReport {
    /// Vertices `I`.
    pub vertices: usize,
    /// Vertices with some helper weight (their primaries' weights are the artist's times
    /// `1 - s_i`); every other vertex has the artist's weights bit for bit.
    pub vertices_touched: usize,
    /// Vertices whose artist weights use all `K` influences: no helper may weight them.
    pub vertices_without_room: usize,
    /// `K`: influences per vertex of the output.
    pub influences: usize,
    /// Largest helper share `s_i = sum_h w_ih` over the vertices.
    pub max_helper_share: f64,
    /// Training RMSE of the artist's skin alone (no helper), exact, metres.
    pub artist_rmse: f64,
    /// Largest training vertex error of the artist's skin alone, metres.
    pub artist_max_error: f64,
}

impl KeepSkinReport {
    pub(crate) fn new(
        fx: &FixedSkin,
        weights: &SparseWeights,
        cfg: &FitConfig,
        artist: ExactError,
    ) -> Self {
        let iv = weights.vertex_count();
        let (mut touched, mut share) = (0, 0.0f64);
        for i in 0..iv {
            let s: f64 = weights
                .vertex(i)
                .filter(|&(j, w)| j as usize >= fx.primaries && w > 0.0)
                .map(|(_, w)| w)
                .sum();
            if s > 0.0 {
                touched += 1;
            }
            share = share.max(s);
        }
        let without = (0..iv).filter(|&i| fx.nonzeros(i) >= cfg.weights.influences).count();
        KeepSkinReport {
            vertices: iv,
            vertices_touched: touched,
            vertices_without_room: without,
            influences: cfg.weights.influences,
            max_helper_share: share,
            artist_rmse: artist.rmse,
            artist_max_error: artist.max_error,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{make, SyntheticSpec};
    use crate::{fit_helpers, fit_helpers_keep_skin, FitConfig, IterationReport};

    fn quiet() -> impl FnMut(&IterationReport) {
        |_r: &IterationReport| {}
    }

    /// The data's true weights are `(1 - w_h) a_ij` over the artist's skin `a` (the tube's
    /// primaries' weights without the knee-cap helper) plus one rigid helper: the answer is
    /// known and of keep-skin form.
    fn known() -> (crate::synthetic::Synthetic<f64>, SparseWeights) {
        let spec = SyntheticSpec { helper: true, examples: 60, ..SyntheticSpec::small() };
        let artist = make::<f64>(&SyntheticSpec { helper: false, ..spec.clone() }).weights;
        (make::<f64>(&spec), artist)
    }

    /// The invariant of [`crate::weights::FixedSkin`]: at every vertex, with `s` the helpers'
    /// weights summed in increasing bone order, each primary's weight is exactly
    /// `(1 - s) a_ij` (`a_ij` itself, bit for bit, where no helper weights the vertex), the
    /// primaries are the artist's, the weights sum to 1 and use at most `K` slots. Returns the
    /// vertices some helper weights.
    fn check_kept(w: &SparseWeights, artist: &SparseWeights, jn: usize, k: usize) -> usize {
        assert_eq!(w.influences, k);
        let mut touched = 0;
        for i in 0..w.vertex_count() {
            let mut helpers: Vec<(u32, f64)> =
                w.vertex(i).filter(|&(j, x)| j as usize >= jn && x > 0.0).collect();
            helpers.sort_by_key(|x| x.0);
            let mut s = 0.0;
            for &(_, x) in &helpers {
                s += x;
            }
            touched += (s > 0.0) as usize;
            let scale = (1.0f64 - s).max(0.0);
            let mut got: Vec<(u32, u64)> = w
                .vertex(i)
                .filter(|&(j, x)| (j as usize) < jn && x > 0.0)
                .map(|(j, x)| (j, x.to_bits()))
                .collect();
            let mut want: Vec<(u32, u64)> = artist
                .vertex(i)
                .filter(|&(_, a)| a > 0.0 && scale * a > 0.0)
                .map(|(j, a)| (j, if s == 0.0 { a } else { scale * a }.to_bits()))
                .collect();
            got.sort();
            want.sort();
            if got.is_empty() && s >= 1.0 - 1e-12 {
                continue; // the helpers take the whole weight: no primary kept
            }
            assert_eq!(got, want, "vertex {i}: primaries' weights are not the artist's x {scale}");
            let sum: f64 = w.vertex(i).map(|x| x.1).sum();
            assert!((sum - 1.0).abs() < 1e-12, "vertex {i}: sum {sum}");
            assert!(w.vertex(i).all(|x| x.1 >= 0.0));
        }
        touched
    }

    #[test]
    fn keep_skin_keeps_the_artists_weights_and_recovers_the_known_helper() {
        let (syn, artist) = known();
        let data = syn.fit_data();
        let h = data.height();
        let cfg = FitConfig { helpers: 1, ..FitConfig::default() };
        let (fit, report) = fit_helpers_keep_skin(&data, &cfg, &artist, &mut quiet()).unwrap();
        let touched = check_kept(&fit.rig.weights, &artist, 3, 4);
        assert_eq!(report.vertices_touched, touched);
        assert!(touched > 0 && touched < data.vertex_count(), "{touched} vertices touched");
        assert_eq!(report.vertices_without_room, 0, "the artist uses at most 2 of 4 slots");
        // The artist's skin alone misses the helper; with it the known answer is reached.
        assert!(report.artist_rmse > 1e-3 * h, "artist alone {}", report.artist_rmse);
        assert!(
            fit.report.rmse < 1e-6 * h && fit.report.rmse < 1e-3 * report.artist_rmse,
            "keep-skin {} vs the artist's skin alone {} (height {h})",
            fit.report.rmse,
            report.artist_rmse
        );
        fit.rig.validate().unwrap();
        // No helper: the artist's skin, bit for bit, and its error.
        let none = FitConfig { helpers: 0, ..FitConfig::default() };
        let (fit0, r0) = fit_helpers_keep_skin(&data, &none, &artist, &mut quiet()).unwrap();
        assert_eq!(check_kept(&fit0.rig.weights, &artist, 3, 4), 0);
        assert_eq!(r0.vertices_touched, 0);
        assert_eq!(fit0.report.rmse, r0.artist_rmse);
        // The free fit re-solves the primaries' weights: not the artist's.
        let free = fit_helpers(&data, &cfg, &mut quiet()).unwrap();
        assert!(free.rig.weights != fit.rig.weights);
    }

    /// The same bytes for 1 and 2 threads.
    #[test]
    fn keep_skin_is_bit_identical_for_1_and_2_threads() {
        let (syn, artist) = known();
        let data = syn.fit_data();
        let cfg = FitConfig { helpers: 2, iterations: 5, ..FitConfig::default() };
        let run = |n: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
            pool.install(|| fit_helpers_keep_skin(&data, &cfg, &artist, &mut quiet()).unwrap())
        };
        let ((a, ra), (b, rb)) = (run(1), run(2));
        assert_eq!(a.rig.weights, b.rig.weights);
        assert_eq!(a.helper_transforms, b.helper_transforms);
        assert_eq!(a.report.rmse.to_bits(), b.report.rmse.to_bits());
        assert_eq!(ra, rb);
    }

    /// A vertex whose artist weights fill all `K` slots gets no helper and keeps its weights;
    /// more artist non-zeros than `K` is refused, naming the vertex.
    #[test]
    fn vertices_without_room_keep_the_artists_weights_and_too_few_slots_are_refused() {
        let (syn, artist) = known();
        let data = syn.fit_data();
        let mut cfg = FitConfig { helpers: 2, iterations: 5, ..FitConfig::default() };
        cfg.weights.influences = 2;
        let (fit, report) = fit_helpers_keep_skin(&data, &cfg, &artist, &mut quiet()).unwrap();
        let full: Vec<usize> = (0..data.vertex_count())
            .filter(|&i| artist.vertex(i).filter(|x| x.1 > 0.0).count() == 2)
            .collect();
        assert!(!full.is_empty());
        assert_eq!(report.vertices_without_room, full.len());
        check_kept(&fit.rig.weights, &artist, 3, 2);
        for &i in &full {
            assert!(
                fit.rig.weights.vertex(i).all(|(j, x)| j < 3 || x == 0.0),
                "vertex {i} has no room but a helper weight"
            );
        }
        cfg.weights.influences = 1;
        let e = fit_helpers_keep_skin(&data, &cfg, &artist, &mut quiet()).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("artist skin") && msg.contains("vertex") && msg.contains("2 non-zero"),
            "{msg}"
        );
        // A skin of another mesh is refused.
        let short = SparseWeights {
            influences: artist.influences,
            bones: artist.bones[..artist.influences * 10].to_vec(),
            weights: artist.weights[..artist.influences * 10].to_vec(),
        };
        cfg.weights.influences = 4;
        let e = fit_helpers_keep_skin(&data, &cfg, &short, &mut quiet()).unwrap_err();
        assert!(matches!(e, FitError::Input { what: "artist skin", .. }), "{e}");
    }

    fn source(syn: &crate::synthetic::Synthetic<f64>, artist: &SparseWeights) -> SkinnedMesh {
        SkinnedMesh {
            mesh: syn.bind.clone(),
            skeleton: syn.skeleton.clone(),
            weights: Some(artist.clone()),
            joint_nodes: (0..syn.skeleton.joint_count()).collect(),
            mesh_node: 0,
            skin: Some(0),
            exact: false,
        }
    }

    /// Joints by name, vertices by order or by position (a source with duplicated, unwelded
    /// vertices), and the errors: no weights, a weighted joint the skeleton lacks, another mesh.
    #[test]
    fn artist_skin_maps_by_name_and_position_and_names_what_does_not_match() {
        let (syn, artist) = known();
        let src = source(&syn, &artist);
        let a = map_artist_skin(&src, &syn.bind, &syn.skeleton).unwrap();
        assert_eq!(a.mapping, VertexMapping::Order);
        assert_eq!(a.weights, artist);
        assert_eq!(a.joints, vec!["hip", "knee", "ankle"]);
        // Joints in another order in the source: remapped by name.
        let mut swapped = src.clone();
        swapped.skeleton.joints.swap(1, 2);
        let w = swapped.weights.as_mut().unwrap();
        for j in &mut w.bones {
            *j = [0, 2, 1][*j as usize];
        }
        assert_eq!(map_artist_skin(&swapped, &syn.bind, &syn.skeleton).unwrap().weights, artist);
        // The source unwelded: every vertex twice (the second copy with other weights, which
        // the first in file order overrides).
        let mut split = src.clone();
        let iv = syn.bind.vertex_count();
        let k = artist.influences;
        split.mesh.positions.extend(syn.bind.positions.clone());
        split.mesh.triangles = syn
            .bind
            .triangles
            .iter()
            .map(|t| if t[0] % 2 == 0 { t.map(|v| v + iv as u32) } else { *t })
            .collect();
        let sw = split.weights.as_mut().unwrap();
        for _ in 0..iv {
            for s in 0..k {
                sw.bones.push(0);
                sw.weights.push(if s == 0 { 1.0 } else { 0.0 });
            }
        }
        let m = map_artist_skin(&split, &syn.bind, &syn.skeleton).unwrap();
        assert_eq!(m.mapping, VertexMapping::Position);
        assert_eq!(m.weights, artist);
        // Errors.
        let mut none = src.clone();
        none.weights = None;
        let e = map_artist_skin(&none, &syn.bind, &syn.skeleton).unwrap_err().to_string();
        assert!(e.contains("no skin weights"), "{e}");
        let mut renamed = src.clone();
        renamed.skeleton.joints[1].name = "Knee_L".into();
        let e = map_artist_skin(&renamed, &syn.bind, &syn.skeleton).unwrap_err().to_string();
        assert!(e.contains("\"Knee_L\"") && e.contains("hip, knee, ankle"), "{e}");
        let mut other = src.clone();
        other.mesh.positions.truncate(iv - 8);
        other.mesh.triangles.retain(|t| t.iter().all(|&v| (v as usize) < iv - 8));
        let w = other.weights.as_mut().unwrap();
        w.bones.truncate((iv - 8) * k);
        w.weights.truncate((iv - 8) * k);
        let e = map_artist_skin(&other, &syn.bind, &syn.skeleton).unwrap_err().to_string();
        assert!(
            e.contains("not the dataset's bind mesh") && e.contains(&format!("{iv} vertices")),
            "{e}"
        );
    }
}
