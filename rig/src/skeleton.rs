//! The primary skeleton: joints, DOF channels and forward kinematics.
//!
//! Maya's joint convention: the local transform of joint `j` is
//! `L_j(theta) = T(t_j) * O_j * Rz(theta_z) * Ry(theta_y) * Rx(theta_x)` (rotate order `xyz`: X is
//! applied first), where `t_j` is the rest translation in the parent's space and `O_j` the rest
//! rotation (Maya's `jointOrient`). DOF channels (`knee.rotateX`) set `theta_x`, `theta_y`,
//! `theta_z`; a channel without a DOF stays 0. The world transform is
//! `W_j = W_parent(j) * L_j`, and the rest-to-pose (skinning) transform of bone `j` is
//! `S_j(theta) = W_j(theta) * W_j(0)^-1`.
use crate::error::ModelError;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// One joint of the primary skeleton.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Joint {
    /// Unique name (a Maya node name: letters, digits, `_`).
    pub name: String,
    /// Parent joint index, always smaller than this joint's index; `None` for a root.
    pub parent: Option<usize>,
    /// Rest translation `t_j` in the parent's space (metres).
    pub translation: Vector3<f64>,
    /// Rest rotation `O_j` (Maya's `jointOrient`).
    pub orient: UnitQuaternion<f64>,
}

/// A rotation channel of a joint, named as in Maya.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Channel {
    #[serde(rename = "rotateX")]
    RotateX,
    #[serde(rename = "rotateY")]
    RotateY,
    #[serde(rename = "rotateZ")]
    RotateZ,
}

impl Channel {
    /// Maya's attribute name: `rotateX`, `rotateY`, `rotateZ`.
    pub fn maya_name(self) -> &'static str {
        match self {
            Channel::RotateX => "rotateX",
            Channel::RotateY => "rotateY",
            Channel::RotateZ => "rotateZ",
        }
    }
    /// Axis index 0, 1, 2.
    pub fn axis(self) -> usize {
        match self {
            Channel::RotateX => 0,
            Channel::RotateY => 1,
            Channel::RotateZ => 2,
        }
    }
    /// Parses `rotateX` / `rotateY` / `rotateZ`.
    pub fn parse(s: &str) -> Option<Channel> {
        match s {
            "rotateX" => Some(Channel::RotateX),
            "rotateY" => Some(Channel::RotateY),
            "rotateZ" => Some(Channel::RotateZ),
            _ => None,
        }
    }
}

/// A primary DOF `d`: one rotation channel of one joint, with limits in radians.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dof {
    /// Joint index.
    pub joint: usize,
    pub channel: Channel,
    /// Lower limit (radians).
    pub lower: f64,
    /// Upper limit (radians).
    pub upper: f64,
}

/// Joints in topological order (parents first) and the DOF channels that drive them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Skeleton {
    /// `J` joints; `joints[j].parent < j`.
    pub joints: Vec<Joint>,
    /// `D` DOF channels, in the order of pose vectors.
    pub dofs: Vec<Dof>,
}

impl Skeleton {
    /// A chain of joints, each the child of the one before (the first is the root), with
    /// identity joint orients: `joints` gives each joint's name and translation from its parent
    /// `(J,)`, `dofs` the DOF channels in order `(D,)`.
    pub fn chain(joints: &[(&str, [f64; 3])], dofs: Vec<Dof>) -> Skeleton {
        Skeleton {
            joints: joints
                .iter()
                .enumerate()
                .map(|(j, &(name, [x, y, z]))| Joint {
                    name: name.into(),
                    parent: j.checked_sub(1),
                    translation: Vector3::new(x, y, z),
                    orient: UnitQuaternion::identity(),
                })
                .collect(),
            dofs,
        }
    }

    /// Checks joint order, unique names, DOF joints and limits.
    pub fn validate(&self) -> Result<(), ModelError> {
        let mut names = std::collections::HashSet::new();
        for (j, joint) in self.joints.iter().enumerate() {
            if let Some(p) = joint.parent {
                if p >= j {
                    return Err(ModelError::JointOrder {
                        joint: j,
                        name: joint.name.clone(),
                        parent: p,
                    });
                }
            }
            if !names.insert(joint.name.as_str()) {
                return Err(ModelError::DuplicateJoint(joint.name.clone()));
            }
            let finite = joint.translation.iter().all(|x| x.is_finite())
                && joint.orient.coords.iter().all(|x| x.is_finite());
            if !finite {
                return Err(ModelError::Invalid(format!(
                    "joint {j} ({}): rest transform is not finite",
                    joint.name
                )));
            }
        }
        for (d, dof) in self.dofs.iter().enumerate() {
            if dof.joint >= self.joints.len() {
                return Err(ModelError::DofJoint {
                    dof: d,
                    joint: dof.joint,
                    joints: self.joints.len(),
                });
            }
            if !(dof.lower.is_finite() && dof.upper.is_finite()) || dof.lower > dof.upper {
                return Err(ModelError::DofLimits {
                    dof: d,
                    name: self.dof_name(d),
                    lower: dof.lower,
                    upper: dof.upper,
                });
            }
        }
        Ok(())
    }

    /// `J`.
    pub fn joint_count(&self) -> usize {
        self.joints.len()
    }
    /// `D`.
    pub fn dof_count(&self) -> usize {
        self.dofs.len()
    }
    /// Index of the joint called `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }
    /// `joint.channel`, e.g. `knee.rotateX`.
    pub fn dof_name(&self, d: usize) -> String {
        let dof = &self.dofs[d];
        let joint = self.joints.get(dof.joint).map(|j| j.name.as_str()).unwrap_or("?");
        format!("{joint}.{}", dof.channel.maya_name())
    }
    /// All DOF names, in pose order.
    pub fn dof_names(&self) -> Vec<String> {
        (0..self.dofs.len()).map(|d| self.dof_name(d)).collect()
    }

    fn check_pose(&self, pose: &[f64]) -> Result<(), ModelError> {
        if pose.len() != self.dofs.len() {
            return Err(ModelError::PoseLength { expected: self.dofs.len(), found: pose.len() });
        }
        Ok(())
    }

    /// Local transforms `L_j(theta)`. `pose`: `(D,)` radians; `out`: `(J,)`. Allocates nothing.
    pub fn local_transforms(
        &self,
        pose: &[f64],
        out: &mut [Isometry3<f64>],
    ) -> Result<(), ModelError> {
        self.check_pose(pose)?;
        assert_eq!(out.len(), self.joints.len(), "out must hold one transform per joint");
        for (j, joint) in self.joints.iter().enumerate() {
            let mut angles = [0.0f64; 3];
            for (d, dof) in self.dofs.iter().enumerate() {
                if dof.joint == j {
                    angles[dof.channel.axis()] += pose[d];
                }
            }
            out[j] = Isometry3::from_parts(
                Translation3::from(joint.translation),
                joint.orient * euler_xyz(angles),
            );
        }
        Ok(())
    }

    /// World transforms `W_j(theta)`. `pose`: `(D,)` radians; `out`: `(J,)`. Allocates nothing.
    pub fn world_transforms(
        &self,
        pose: &[f64],
        out: &mut [Isometry3<f64>],
    ) -> Result<(), ModelError> {
        self.local_transforms(pose, out)?;
        for j in 0..self.joints.len() {
            if let Some(p) = self.joints[j].parent {
                out[j] = out[p] * out[j];
            }
        }
        Ok(())
    }

    /// World transforms of the bind pose (every DOF 0). Shape `(J,)`.
    pub fn rest_world_transforms(&self) -> Vec<Isometry3<f64>> {
        let mut out = vec![Isometry3::identity(); self.joints.len()];
        let zeros = vec![0.0; self.dofs.len()];
        self.world_transforms(&zeros, &mut out).expect("zero pose has the right length");
        out
    }

    /// Rest-to-pose transforms `S_j(theta) = W_j(theta) W_j(0)^-1`. `rest_inv`: `(J,)`, the inverses
    /// of [`Skeleton::rest_world_transforms`]; `out`: `(J,)`. Allocates nothing.
    pub fn skinning_transforms(
        &self,
        pose: &[f64],
        rest_inv: &[Isometry3<f64>],
        out: &mut [Isometry3<f64>],
    ) -> Result<(), ModelError> {
        self.world_transforms(pose, out)?;
        for (o, r) in out.iter_mut().zip(rest_inv) {
            *o *= r;
        }
        Ok(())
    }

    /// Convenience: allocates and returns `S_j(theta)`, shape `(J,)`.
    pub fn skinning_transforms_vec(&self, pose: &[f64]) -> Result<Vec<Isometry3<f64>>, ModelError> {
        let rest_inv: Vec<_> = self.rest_world_transforms().iter().map(|t| t.inverse()).collect();
        let mut out = vec![Isometry3::identity(); self.joints.len()];
        self.skinning_transforms(pose, &rest_inv, &mut out)?;
        Ok(out)
    }
}

/// `Rz(c) * Ry(b) * Rx(a)` for `angles = [a, b, c]`: Maya's rotate order `xyz`.
pub fn euler_xyz(angles: [f64; 3]) -> UnitQuaternion<f64> {
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), angles[0]);
    let ry = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), angles[1]);
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angles[2]);
    rz * ry * rx
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Point3;

    fn chain() -> Skeleton {
        let mut s = Skeleton::chain(
            &[("hip", [0.0, 2.0, 0.0]), ("knee", [0.0, -1.0, 0.0]), ("ankle", [0.0, -1.0, 0.0])],
            vec![
                Dof { joint: 0, channel: Channel::RotateX, lower: -1.0, upper: 1.0 },
                Dof { joint: 0, channel: Channel::RotateZ, lower: -1.0, upper: 1.0 },
                Dof { joint: 1, channel: Channel::RotateX, lower: 0.0, upper: 2.0 },
            ],
        );
        s.joints[1].orient = UnitQuaternion::from_euler_angles(0.0, 0.3, 0.0);
        s
    }

    #[test]
    fn zero_pose_is_bind_pose_exactly() {
        let s = chain();
        s.validate().unwrap();
        let m = s.skinning_transforms_vec(&[0.0, 0.0, 0.0]).unwrap();
        for t in m {
            let p = t * Point3::new(0.3, -0.7, 1.1);
            assert!((p - Point3::new(0.3, -0.7, 1.1)).norm() < 1e-15);
        }
    }

    #[test]
    fn known_rotation_gives_known_matrix() {
        let s = chain();
        // Hip flexion of 90 degrees about X: the knee at (0,1,0) moves to (0,2,-1).
        let w = {
            let mut w = vec![Isometry3::identity(); 3];
            s.world_transforms(&[std::f64::consts::FRAC_PI_2, 0.0, 0.0], &mut w).unwrap();
            w
        };
        let knee = w[1].translation.vector;
        assert_relative_eq!(knee, Vector3::new(0.0, 2.0, -1.0), epsilon = 1e-12);
        // Rz * Rx order: rotateX first, then rotateZ.
        let q = euler_xyz([0.5, 0.0, 0.25]);
        let expect = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.25)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.5);
        assert_relative_eq!(
            q.to_rotation_matrix().matrix(),
            expect.to_rotation_matrix().matrix(),
            epsilon = 1e-15
        );
        // The skinning transform of the knee rotates points about the knee's rest position.
        let m = s.skinning_transforms_vec(&[0.0, 0.0, std::f64::consts::FRAC_PI_2]).unwrap();
        let knee_rest = Point3::new(0.0, 1.0, 0.0);
        assert_relative_eq!(m[1] * knee_rest, knee_rest, epsilon = 1e-12);
    }

    #[test]
    fn bad_limits_and_order_are_errors() {
        let mut s = chain();
        s.dofs[2].lower = 3.0;
        assert!(matches!(s.validate(), Err(ModelError::DofLimits { dof: 2, .. })));
        let mut s = chain();
        s.joints[1].parent = Some(2);
        assert!(matches!(s.validate(), Err(ModelError::JointOrder { joint: 1, .. })));
        assert!(matches!(
            chain().skinning_transforms_vec(&[0.0]),
            Err(ModelError::PoseLength { .. })
        ));
    }
}
