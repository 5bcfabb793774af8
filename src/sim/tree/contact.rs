//! The ground the tree backend's contact points meet, and the constants of its soft
//! contact model.

use std::sync::Arc;

use super::spatial::V3;
use crate::sim::terrain::{HeightGrid, Terrain};

/// Soft-contact and solver settings of the tree backend, stated once.
///
/// Contacts and joint limits are velocity-level constraints solved together by
/// projected Gauss-Seidel on their Delassus operator (`J M^-1 Jᵀ`, applied through the
/// factored mass matrix), warm-started from the previous step's impulses. Penetration
/// deeper than `slop` is removed at `erp` of its depth per step; `regularization` adds
/// that fraction of each row's diagonal to it (compliance, as MuJoCo's impedance
/// (1 - d) / d with d = 0.9), which keeps redundant contacts (four corners of a sole)
/// well posed; friction and joint-limit rows get `rigid_regularization` (near-rigid, so
/// a block held by friction does not creep and a saturated motor does not push a joint
/// measurably past its limit). A point or joint becomes a row when it is within the
/// margin, or will be after this step at its present speed (no tunnelling).
#[derive(Clone, Copy, Debug)]
pub struct ContactParams {
    /// Gauss-Seidel sweeps at most; the solve ends early once a sweep changes no impulse
    /// by more than `tolerance` (N s).
    pub iterations: usize,
    pub tolerance: f64,
    pub erp: f64,
    pub slop: f64,
    pub regularization: f64,
    pub rigid_regularization: f64,
    /// Points closer to the ground than this (m) become (speculative) contacts.
    pub margin: f64,
    /// Joints closer to a limit than this (rad) get a limit row.
    pub limit_margin: f64,
}

impl Default for ContactParams {
    fn default() -> Self {
        ContactParams {
            iterations: 30,
            tolerance: 1e-6,
            erp: 0.2,
            slop: 5e-4,
            regularization: 0.1,
            rigid_regularization: 0.01,
            margin: 0.01,
            limit_margin: 0.02,
        }
    }
}

/// The terrain surface: the plane z = 0, or the terrain's height grid as triangles.
#[derive(Clone, Debug)]
pub enum Ground {
    Flat,
    Grid(Arc<HeightGrid>),
}

impl Ground {
    pub fn of(terrain: &Terrain) -> Ground {
        match &terrain.grid {
            Some(g) => Ground::Grid(g.clone()),
            None => Ground::Flat,
        }
    }

    /// Signed distance of `p` above the surface, measured along the normal of the
    /// surface triangle under it, and that normal (both for the plane z = 0 outside the
    /// grid). Each grid cell is split along its (0,0)-(1,1) diagonal.
    pub fn distance(&self, p: &V3) -> (f64, V3) {
        let Ground::Grid(g) = self else {
            return (p.z, V3::z());
        };
        let fx = (p.x - g.x0) / g.resolution;
        let fy = (p.y - g.y0) / g.resolution;
        if !(fx >= 0.0 && fy >= 0.0) {
            return (p.z, V3::z());
        }
        let (ix, iy) = (fx.floor() as usize, fy.floor() as usize);
        if ix + 1 >= g.nx || iy + 1 >= g.ny {
            return (p.z, V3::z());
        }
        let (tx, ty) = (fx - ix as f64, fy - iy as f64);
        let h = |i: usize, j: usize| g.heights[j * g.nx + i] as f64;
        // The triangle's plane: height at the corner and its slopes along x and y.
        let (h0, sx, sy, cx, cy) = if tx >= ty {
            let h0 = h(ix, iy);
            (
                h0,
                h(ix + 1, iy) - h0,
                h(ix + 1, iy + 1) - h(ix + 1, iy),
                ix,
                iy,
            )
        } else {
            let h0 = h(ix, iy);
            (
                h0,
                h(ix + 1, iy + 1) - h(ix, iy + 1),
                h(ix, iy + 1) - h0,
                ix,
                iy,
            )
        };
        let (gx, gy) = (sx / g.resolution, sy / g.resolution);
        let n = V3::new(-gx, -gy, 1.0).normalize();
        let corner = V3::new(
            g.x0 + cx as f64 * g.resolution,
            g.y0 + cy as f64 * g.resolution,
            h0,
        );
        ((p - corner).dot(&n), n)
    }
}

/// Two unit tangents completing the normal `n` to a right-handed frame.
pub fn tangents(n: &V3) -> (V3, V3) {
    let seed = if n.x.abs() < 0.9 { V3::x() } else { V3::y() };
    let t1 = (seed - n * n.dot(&seed)).normalize();
    (t1, n.cross(&t1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_triangles_interpolate_the_vertex_heights() {
        let g = HeightGrid {
            x0: 0.0,
            y0: 0.0,
            resolution: 0.5,
            nx: 3,
            ny: 3,
            heights: vec![0.0, 0.1, 0.3, 0.2, 0.4, 0.1, 0.0, 0.0, 0.5],
        };
        let ground = Ground::Grid(Arc::new(g.clone()));
        // Vertices inside the grid (the last row and column border the plane outside it,
        // as `HeightGrid::height_at` has it).
        for (x, y) in [(0.0, 0.0), (0.5, 0.0), (0.5, 0.5), (0.0, 0.5)] {
            let z = g.height_at(x, y);
            let (d, n) = ground.distance(&V3::new(x, y, z));
            assert!(d.abs() < 1e-6, "vertex ({x}, {y}) at {d}");
            assert!(n.z > 0.0);
        }
        // Straight above a point on a tilted triangle, the distance is the height gap
        // times the normal's z.
        let (d, n) = ground.distance(&V3::new(0.3, 0.1, 1.0));
        let (d0, _) = ground.distance(&V3::new(0.3, 0.1, 0.0));
        assert!(((d - d0) - n.z).abs() < 1e-9);
        let (d, n) = Ground::Flat.distance(&V3::new(3.0, -2.0, 0.25));
        assert_eq!((d, n), (0.25, V3::z()));
    }
}
