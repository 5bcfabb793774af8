//! Spatial (6D) vectors and inertias in body coordinates, as in Featherstone's *Rigid
//! Body Dynamics Algorithms*: motion vectors (angular, linear), force vectors (moment,
//! force), and the parent-to-child coordinate transform. Written out on 3-vectors rather
//! than 6x6 matrices: the tree algorithms only ever need these few products.

use nalgebra::{Matrix3, Vector3};

pub type V3 = Vector3<f64>;
pub type M3 = Matrix3<f64>;

/// A motion vector: angular velocity `w` and the linear velocity `v` of the point at
/// the frame's origin.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Motion {
    pub w: V3,
    pub v: V3,
}

/// A force vector: moment `n` about the frame's origin and force `f`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Force {
    pub n: V3,
    pub f: V3,
}

impl Motion {
    pub const ZERO: Motion = Motion {
        w: V3::new(0.0, 0.0, 0.0),
        v: V3::new(0.0, 0.0, 0.0),
    };

    /// `self x m` (the motion cross product).
    pub fn cross_motion(&self, m: &Motion) -> Motion {
        Motion {
            w: self.w.cross(&m.w),
            v: self.w.cross(&m.v) + self.v.cross(&m.w),
        }
    }

    /// `self x* f` (the force cross product).
    pub fn cross_force(&self, f: &Force) -> Force {
        Force {
            n: self.w.cross(&f.n) + self.v.cross(&f.f),
            f: self.w.cross(&f.f),
        }
    }

    pub fn add(&self, o: &Motion) -> Motion {
        Motion {
            w: self.w + o.w,
            v: self.v + o.v,
        }
    }

    pub fn dot(&self, f: &Force) -> f64 {
        self.w.dot(&f.n) + self.v.dot(&f.f)
    }
}

impl Force {
    pub const ZERO: Force = Force {
        n: V3::new(0.0, 0.0, 0.0),
        f: V3::new(0.0, 0.0, 0.0),
    };

    pub fn add(&self, o: &Force) -> Force {
        Force {
            n: self.n + o.n,
            f: self.f + o.f,
        }
    }

    pub fn sub(&self, o: &Force) -> Force {
        Force {
            n: self.n - o.n,
            f: self.f - o.f,
        }
    }

    pub fn scale(&self, s: f64) -> Force {
        Force {
            n: self.n * s,
            f: self.f * s,
        }
    }
}

/// The coordinate transform from a parent frame to a child frame whose origin is at `r`
/// (parent coordinates) and whose axes are the columns of `e`ᵀ: a vector `x` in parent
/// coordinates is `e * x` in the child's.
#[derive(Clone, Copy, Debug)]
pub struct Xform {
    pub e: M3,
    pub r: V3,
}

impl Xform {
    /// A parent motion vector in child coordinates.
    pub fn motion(&self, m: &Motion) -> Motion {
        Motion {
            w: self.e * m.w,
            v: self.e * (m.v - self.r.cross(&m.w)),
        }
    }

    /// A child force vector in parent coordinates (the transpose map).
    pub fn force_to_parent(&self, f: &Force) -> Force {
        let ef = self.e.tr_mul(&f.f);
        Force {
            n: self.e.tr_mul(&f.n) + self.r.cross(&ef),
            f: ef,
        }
    }
}

/// A rigid-body spatial inertia about a frame's origin: mass `m`, first moment `h` (mass
/// times the centre of mass) and the rotational inertia `i` about the origin.
#[derive(Clone, Copy, Debug)]
pub struct Inertia {
    pub m: f64,
    pub h: V3,
    pub i: M3,
}

/// `[x]ᵀ[x] = |x|² 1 - x xᵀ`: the inertia of a unit point mass at `x`.
fn point_inertia(x: &V3) -> M3 {
    M3::from_diagonal_element(x.dot(x)) - x * x.transpose()
}

impl Inertia {
    pub const ZERO: Inertia = Inertia {
        m: 0.0,
        h: V3::new(0.0, 0.0, 0.0),
        i: M3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// Mass `m` with its centre at `c` and rotational inertia `ic` about the centre.
    pub fn from_com(m: f64, c: &V3, ic: &M3) -> Inertia {
        Inertia {
            m,
            h: c * m,
            i: ic + point_inertia(c) * m,
        }
    }

    /// Centre of mass (the origin for a massless body).
    pub fn com(&self) -> V3 {
        if self.m > 0.0 {
            self.h / self.m
        } else {
            V3::zeros()
        }
    }

    pub fn add(&self, o: &Inertia) -> Inertia {
        Inertia {
            m: self.m + o.m,
            h: self.h + o.h,
            i: self.i + o.i,
        }
    }

    /// `I * m`: the momentum of a body moving with `v`.
    pub fn apply(&self, v: &Motion) -> Force {
        Force {
            n: self.i * v.w + self.h.cross(&v.v),
            f: v.v * self.m - self.h.cross(&v.w),
        }
    }

    /// This (child) inertia expressed about the parent frame of `x`: Xᵀ I X.
    pub fn to_parent(&self, x: &Xform) -> Inertia {
        let hy = x.e.tr_mul(&self.h);
        let r = x.r;
        let rot = x.e.transpose() * self.i * x.e;
        let cross =
            M3::from_diagonal_element(2.0 * r.dot(&hy)) - hy * r.transpose() - r * hy.transpose();
        Inertia {
            m: self.m,
            h: r * self.m + hy,
            i: rot + point_inertia(&r) * self.m + cross,
        }
    }
}

/// The rotation by `angle` about the unit `axis` (Rodrigues).
pub fn axis_angle(axis: &V3, angle: f64) -> M3 {
    let (s, c) = angle.sin_cos();
    let k = axis.cross_matrix();
    M3::identity() + k * s + k * k * (1.0 - c)
}

/// The rotation `exp([w] dt)`: turning by `w` (rad/s, own coordinates) for `dt`.
pub fn exp_rotation(w: &V3, dt: f64) -> M3 {
    let angle = w.norm() * dt;
    if angle < 1e-12 {
        return M3::identity() + w.cross_matrix() * dt;
    }
    axis_angle(&(w / w.norm()), angle)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn xform() -> Xform {
        Xform {
            e: axis_angle(&V3::new(0.3, -0.5, 0.8).normalize(), 0.9),
            r: V3::new(0.2, -0.4, 0.7),
        }
    }

    fn inertia() -> Inertia {
        Inertia::from_com(
            2.5,
            &V3::new(0.1, 0.05, -0.2),
            &M3::new(0.3, 0.01, -0.02, 0.01, 0.2, 0.03, -0.02, 0.03, 0.1),
        )
    }

    #[test]
    fn power_is_invariant_under_the_transform() {
        let x = xform();
        let m = Motion {
            w: V3::new(0.4, -1.0, 0.3),
            v: V3::new(1.5, 0.2, -0.7),
        };
        let f = Force {
            n: V3::new(-0.2, 0.6, 1.1),
            f: V3::new(3.0, -1.0, 0.5),
        };
        // (X m) . f_child = m . (Xᵀ f_child)
        let lhs = x.motion(&m).dot(&f);
        let rhs = m.dot(&x.force_to_parent(&f));
        assert!((lhs - rhs).abs() < 1e-12, "{lhs} vs {rhs}");
    }

    #[test]
    fn inertia_moved_to_the_parent_gives_the_same_momentum() {
        let (x, i) = (xform(), inertia());
        let m = Motion {
            w: V3::new(0.4, -1.0, 0.3),
            v: V3::new(1.5, 0.2, -0.7),
        };
        // Xᵀ I X m, computed two ways.
        let direct = x.force_to_parent(&i.apply(&x.motion(&m)));
        let moved = i.to_parent(&x).apply(&m);
        assert!((direct.n - moved.n).norm() < 1e-12);
        assert!((direct.f - moved.f).norm() < 1e-12);
    }
}
