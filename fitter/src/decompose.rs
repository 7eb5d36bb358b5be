//! Plain skinning decomposition: no skeleton, all bones free (SSDR / Dem Bones' job).
pub use crate::ssdr::dense_weights;
