//! The robot's left-right mirror: reflection through the base's sagittal (x-z) plane,
//! derived from the URDF rather than written by hand. A dof's partner is the joint whose
//! name swaps `left` and `right` (itself when it has neither), and its sign comes from
//! the two joint axes at the zero pose: a reflection maps a rotation about axis `a` by
//! `q` to a rotation about `-R a` by `q` (R = diag(1, -1, 1); angular quantities are
//! pseudovectors), so pitch joints keep their sign and roll and yaw joints flip it.

use anyhow::{Result, bail};
use nalgebra::{Isometry3, Vector3};

use super::model::{JointKind, KinematicModel};
pub use crate::core::permutation::SignedPermutation;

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
