//! The robot's left-right mirror: reflection through the base's sagittal (x-z) plane,
//! derived from the URDF rather than written by hand. A dof's partner is the joint whose
//! name swaps `left` and `right` (itself when it has neither), and its sign comes from
//! the two joint axes at the zero pose: a reflection maps a rotation about axis `a` by
//! `q` to a rotation about `-R a` by `q` (R = diag(1, -1, 1); angular quantities are
//! pseudovectors), so pitch joints keep their sign and roll and yaw joints flip it.

use anyhow::{Result, bail};
use nalgebra::{Isometry3, Vector3};

use super::model::{JointKind, KinematicModel};

/// A signed permutation: `out[to[i]] = sign[i] * x[i]`. Mirrors are involutions, so
/// applying one twice gives the input back.
#[derive(Clone, Debug, PartialEq)]
pub struct SignedPermutation {
    pub to: Vec<usize>,
    pub sign: Vec<f64>,
}

impl SignedPermutation {
    pub fn identity(n: usize) -> SignedPermutation {
        SignedPermutation {
            to: (0..n).collect(),
            sign: vec![1.0; n],
        }
    }

    pub fn len(&self) -> usize {
        self.to.len()
    }

    pub fn is_empty(&self) -> bool {
        self.to.is_empty()
    }

    pub fn apply(&self, x: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; x.len()];
        for (i, v) in x.iter().enumerate() {
            out[self.to[i]] = self.sign[i] * v;
        }
        out
    }

    /// Applies the permutation to every row of a row-major `[rows x len]` batch.
    pub fn apply_rows(&self, batch: &[f32]) -> Vec<f32> {
        let n = self.len();
        let mut out = vec![0.0f32; batch.len()];
        for (row, o) in batch.chunks(n).zip(out.chunks_mut(n)) {
            for (i, v) in row.iter().enumerate() {
                o[self.to[i]] = self.sign[i] as f32 * v;
            }
        }
        out
    }

    /// Appends `other` acting on the entries after this one's.
    pub fn extend(&mut self, other: &SignedPermutation) {
        let off = self.len();
        self.to.extend(other.to.iter().map(|t| t + off));
        self.sign.extend(&other.sign);
    }

    /// Appends `n` entries multiplied by `sign` each, in place.
    pub fn extend_signs(&mut self, signs: &[f64]) {
        let off = self.len();
        self.to.extend((0..signs.len()).map(|i| i + off));
        self.sign.extend(signs);
    }
}

/// The name of the mirror-image element: `left` and `right` swapped.
pub fn mirror_name(name: &str) -> String {
    const MARK: &str = "\u{1}";
    name.replace("left", MARK)
        .replace("right", "left")
        .replace(MARK, "right")
}

/// The joint-space mirror of `model` (one entry per dof).
pub fn joint_mirror(model: &KinematicModel) -> Result<SignedPermutation> {
    let poses = model.forward(&vec![0.0; model.dof_count()], &Isometry3::identity());
    // Each dof's axis in the base frame at the zero pose.
    let axis = |j: usize| -> Vector3<f64> {
        let joint = &model.joints[j];
        (poses[joint.parent] * joint.origin)
            .rotation
            .transform_vector(&joint.axis)
    };
    let names = model.dof_names();
    let mut out = SignedPermutation::identity(names.len());
    for (d, name) in names.iter().enumerate() {
        let partner_name = mirror_name(name);
        let Some(p) = names.iter().position(|n| *n == partner_name) else {
            bail!(
                "robot {}: joint {name} has no mirror image {partner_name}",
                model.name
            );
        };
        let (ja, jb) = (model.dofs[d], model.dofs[p]);
        if model.joints[ja].kind == JointKind::Prismatic {
            bail!(
                "robot {}: joint {name} is prismatic; mirrors cover revolute joints",
                model.name
            );
        }
        let a = axis(ja);
        let reflected = -Vector3::new(a.x, -a.y, a.z);
        let s = reflected.dot(&axis(jb));
        if (s.abs() - 1.0).abs() > 1e-6 {
            bail!(
                "robot {}: joints {name} and {partner_name} are not mirror images (axes {:?} and {:?})",
                model.name,
                a.as_slice(),
                axis(jb).as_slice()
            );
        }
        out.to[d] = p;
        out.sign[d] = s.signum();
    }
    Ok(out)
}
