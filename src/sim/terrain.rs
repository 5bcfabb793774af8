//! Terrains (`terrains/*.toml`): an infinite plane, or a grid of tiles as in legged_gym,
//! one row per difficulty level and one column per terrain type (flat, rough, slopes,
//! stairs, obstacles), built as one heightfield, deterministic from a seed.
//!
//! Tile (level r, column c) is centred at ((r + 0.5) * tile, (c + 0.5) * tile); every
//! tile but rough ones keeps a flat platform at its centre where robots spawn (on rough
//! tiles the spawn height clears the highest bump under the soles), and a flat border surrounds
//! the grid so robots on the outer tiles do not walk off the world.

use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow};
use nalgebra::Vector3;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::core::diag::Diagnostics;
use crate::core::value::Document;

/// The terrain types, in the order columns are allotted to them.
pub const TYPES: [&str; 5] = ["flat", "rough", "slopes", "stairs", "obstacles"];

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainFile {
    pub terrain: TerrainSection,
    #[serde(default)]
    pub rough: RoughParams,
    #[serde(default)]
    pub slopes: SlopeParams,
    #[serde(default)]
    pub stairs: StairParams,
    #[serde(default)]
    pub obstacles: ObstacleParams,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainSection {
    pub name: String,
    #[serde(default)]
    pub description: Option<String>,
    /// Rows of the grid, one per difficulty level.
    #[serde(default = "one")]
    pub levels: usize,
    /// Tiles per row; allotted to the types by their shares.
    #[serde(default = "one")]
    pub columns: usize,
    /// Side of a square tile (m).
    #[serde(default = "default_tile")]
    pub tile_size: f64,
    /// Heightfield cell size (m).
    #[serde(default = "default_resolution")]
    pub resolution: f64,
    /// Flat margin around the grid (m).
    #[serde(default = "default_border")]
    pub border: f64,
    /// Difficulty of the first and the last level, in [0, 1] (linear in between).
    #[serde(default = "default_difficulty")]
    pub difficulty: [f64; 2],
    /// Share of the columns per type; a terrain whose only type is `flat` is a plane.
    pub types: std::collections::BTreeMap<String, f64>,
}

fn one() -> usize {
    1
}
fn default_tile() -> f64 {
    8.0
}
fn default_resolution() -> f64 {
    0.1
}
fn default_border() -> f64 {
    4.0
}
fn default_difficulty() -> [f64; 2] {
    [0.5, 0.5]
}

/// Uniform random heights (legged_gym `random_uniform_terrain`), on a coarser grid and
/// interpolated, so the surface is bumpy rather than spiky.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoughParams {
    /// Amplitude (m) at difficulty 0 and 1: heights uniform in [-a, a].
    pub height: [f64; 2],
    /// Heights are multiples of this (m).
    pub step: f64,
    /// Spacing of the random samples (m).
    pub cell: f64,
}

impl Default for RoughParams {
    fn default() -> Self {
        RoughParams {
            height: [0.01, 0.06],
            step: 0.005,
            cell: 0.2,
        }
    }
}

/// Pyramid slopes up (centre high) or down, alternating between the columns of this type.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlopeParams {
    /// Slope angle (degrees) at difficulty 0 and 1 (HWC-LoCo evaluates up to 20).
    pub angle_deg: [f64; 2],
    pub platform: f64,
}

impl Default for SlopeParams {
    fn default() -> Self {
        SlopeParams {
            angle_deg: [0.0, 20.0],
            platform: 2.0,
        }
    }
}

/// Pyramid stairs up or down, alternating between the columns of this type.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct StairParams {
    /// Step height (m) at difficulty 0 and 1 (IsaacLab's range is 0.05-0.23).
    pub step_height: [f64; 2],
    pub step_width: f64,
    pub platform: f64,
}

impl Default for StairParams {
    fn default() -> Self {
        StairParams {
            step_height: [0.05, 0.20],
            step_width: 0.31,
            platform: 2.0,
        }
    }
}

/// Discrete rectangular blocks of random size and height (legged_gym
/// `discrete_obstacles_terrain`), kept off the central platform.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObstacleParams {
    /// Block height (m) at difficulty 0 and 1; each block is +- this.
    pub height: [f64; 2],
    pub count: usize,
    /// Block side length range (m).
    pub size: [f64; 2],
    pub platform: f64,
}

impl Default for ObstacleParams {
    fn default() -> Self {
        ObstacleParams {
            height: [0.05, 0.20],
            count: 20,
            size: [1.0, 2.0],
            platform: 2.0,
        }
    }
}

/// One tile of the grid.
#[derive(Clone, Debug, Serialize)]
pub struct Tile {
    pub level: usize,
    pub column: usize,
    pub kind: String,
    pub difficulty: f64,
    /// +1 up, -1 down (slopes and stairs); +1 otherwise.
    pub sign: f64,
}

/// Heights on a regular grid: `heights[iy * nx + ix]` at (x0 + ix * res, y0 + iy * res).
#[derive(Clone, Debug)]
pub struct HeightGrid {
    pub x0: f64,
    pub y0: f64,
    pub resolution: f64,
    pub nx: usize,
    pub ny: usize,
    pub heights: Vec<f32>,
}

impl HeightGrid {
    /// Bilinear height at (x, y); 0 outside the grid.
    pub fn height_at(&self, x: f64, y: f64) -> f64 {
        let fx = (x - self.x0) / self.resolution;
        let fy = (y - self.y0) / self.resolution;
        if !(fx >= 0.0 && fy >= 0.0) {
            return 0.0;
        }
        let (ix, iy) = (fx.floor() as usize, fy.floor() as usize);
        if ix + 1 >= self.nx || iy + 1 >= self.ny {
            return 0.0;
        }
        let (tx, ty) = (fx - ix as f64, fy - iy as f64);
        let h = |i: usize, j: usize| self.heights[j * self.nx + i] as f64;
        let a = h(ix, iy) * (1.0 - tx) + h(ix + 1, iy) * tx;
        let b = h(ix, iy + 1) * (1.0 - tx) + h(ix + 1, iy + 1) * tx;
        a * (1.0 - ty) + b * ty
    }
}

/// A built terrain, shared read-only by every env.
#[derive(Clone)]
pub struct Terrain {
    pub name: String,
    pub levels: usize,
    pub columns: usize,
    pub tile_size: f64,
    pub tiles: Vec<Tile>,
    /// None for the infinite plane.
    pub grid: Option<std::sync::Arc<HeightGrid>>,
    /// The rapier shape of the grid, built once (an `Arc`, cloned into each world).
    pub shape: Option<rapier3d::geometry::SharedShape>,
}

impl std::fmt::Debug for Terrain {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Terrain")
            .field("name", &self.name)
            .field("levels", &self.levels)
            .field("columns", &self.columns)
            .finish()
    }
}

impl Terrain {
    /// The infinite flat plane.
    pub fn flat() -> Terrain {
        Terrain {
            name: "flat".into(),
            levels: 1,
            columns: 1,
            tile_size: 8.0,
            tiles: vec![Tile {
                level: 0,
                column: 0,
                kind: "flat".into(),
                difficulty: 0.0,
                sign: 1.0,
            }],
            grid: None,
            shape: None,
        }
    }

    pub fn height_at(&self, x: f64, y: f64) -> f64 {
        self.grid.as_ref().map_or(0.0, |g| g.height_at(x, y))
    }

    /// Centre of tile (level, column), on the terrain surface.
    pub fn tile_origin(&self, level: usize, column: usize) -> Vector3<f64> {
        if self.grid.is_none() {
            return Vector3::zeros();
        }
        let x = (level.min(self.levels - 1) as f64 + 0.5) * self.tile_size;
        let y = (column.min(self.columns - 1) as f64 + 0.5) * self.tile_size;
        Vector3::new(x, y, self.height_at(x, y))
    }

    pub fn tile(&self, level: usize, column: usize) -> &Tile {
        let l = level.min(self.levels - 1);
        let c = column.min(self.columns - 1);
        &self.tiles[l * self.columns + c]
    }

    /// Builds the terrain described by `file`, its random parts drawn from `seed`.
    pub fn build(file: &TerrainFile, seed: u64) -> Result<Terrain> {
        let t = &file.terrain;
        let difficulty = |level: usize| {
            if t.levels <= 1 {
                t.difficulty[0]
            } else {
                t.difficulty[0]
                    + (t.difficulty[1] - t.difficulty[0]) * level as f64 / (t.levels - 1) as f64
            }
        };
        let kinds = allot_columns(&t.types, t.columns)?;
        let mut tiles = Vec::with_capacity(t.levels * t.columns);
        for level in 0..t.levels {
            let mut seen = std::collections::BTreeMap::<&str, usize>::new();
            for (column, kind) in kinds.iter().enumerate() {
                let n = seen.entry(kind.as_str()).or_default();
                let sign = if (kind == "slopes" || kind == "stairs") && *n % 2 == 1 {
                    -1.0
                } else {
                    1.0
                };
                *n += 1;
                tiles.push(Tile {
                    level,
                    column,
                    kind: kind.clone(),
                    difficulty: difficulty(level),
                    sign,
                });
            }
        }
        if kinds.iter().all(|k| k == "flat") {
            let mut flat = Terrain::flat();
            flat.name = t.name.clone();
            return Ok(flat);
        }
        let res = t.resolution;
        let per_tile = (t.tile_size / res).round() as usize;
        let border = (t.border / res).round() as usize;
        let nx = t.levels * per_tile + 2 * border + 1;
        let ny = t.columns * per_tile + 2 * border + 1;
        let mut heights = vec![0.0f32; nx * ny];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for tile in &tiles {
            let mut h = vec![0.0f64; (per_tile + 1) * (per_tile + 1)];
            generate_tile(file, tile, per_tile, res, &mut rng, &mut h);
            let (ox, oy) = (
                border + tile.level * per_tile,
                border + tile.column * per_tile,
            );
            for j in 0..=per_tile {
                for i in 0..=per_tile {
                    heights[(oy + j) * nx + ox + i] = h[j * (per_tile + 1) + i] as f32;
                }
            }
        }
        let grid = HeightGrid {
            x0: -(border as f64) * res,
            y0: -(border as f64) * res,
            resolution: res,
            nx,
            ny,
            heights,
        };
        let shape = Some(heightfield_shape(&grid));
        Ok(Terrain {
            name: t.name.clone(),
            levels: t.levels,
            columns: t.columns,
            tile_size: t.tile_size,
            tiles,
            grid: Some(std::sync::Arc::new(grid)),
            shape,
        })
    }
}

/// The column types by share, as legged_gym allots them: column c takes the first type
/// whose cumulative share exceeds (c + 0.5) / columns.
fn allot_columns(
    shares: &std::collections::BTreeMap<String, f64>,
    columns: usize,
) -> Result<Vec<String>> {
    let total: f64 = TYPES.iter().filter_map(|k| shares.get(*k)).sum();
    if total.is_nan() || total <= 0.0 {
        return Err(anyhow!("terrain.types: no positive share"));
    }
    let mut out = Vec::with_capacity(columns);
    for c in 0..columns {
        let x = (c as f64 + 0.5) / columns as f64;
        let mut acc = 0.0;
        let mut pick = TYPES[0];
        for k in TYPES {
            let s = shares.get(k).copied().unwrap_or(0.0) / total;
            if s <= 0.0 {
                continue;
            }
            pick = k;
            acc += s;
            if x < acc {
                break;
            }
        }
        out.push(pick.to_string());
    }
    Ok(out)
}

fn uniform(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

fn lerp(r: [f64; 2], t: f64) -> f64 {
    r[0] + (r[1] - r[0]) * t
}

/// Heights of one tile, `(n + 1)^2` points spaced `res` apart, row-major in y.
fn generate_tile(
    file: &TerrainFile,
    tile: &Tile,
    n: usize,
    res: f64,
    rng: &mut ChaCha8Rng,
    h: &mut [f64],
) {
    let size = n as f64 * res;
    let centre = size / 2.0;
    let d = tile.difficulty.clamp(0.0, 1.0);
    // Distance from the centre in the max norm (pyramids are square).
    let ring = |i: usize, j: usize| {
        let (x, y) = (i as f64 * res - centre, j as f64 * res - centre);
        x.abs().max(y.abs())
    };
    let at = |i: usize, j: usize| j * (n + 1) + i;
    match tile.kind.as_str() {
        "rough" => {
            let p = &file.rough;
            let amp = lerp(p.height, d);
            let k = (p.cell / res).round().max(1.0) as usize;
            let m = n / k + 2;
            let coarse: Vec<f64> = (0..m * m)
                .map(|_| {
                    let v = (2.0 * uniform(rng) - 1.0) * amp;
                    if p.step > 0.0 {
                        (v / p.step).round() * p.step
                    } else {
                        v
                    }
                })
                .collect();
            for j in 0..=n {
                for i in 0..=n {
                    let (fx, fy) = (i as f64 / k as f64, j as f64 / k as f64);
                    let (ci, cj) = (fx.floor() as usize, fy.floor() as usize);
                    let (tx, ty) = (fx - ci as f64, fy - cj as f64);
                    let c = |a: usize, b: usize| coarse[b.min(m - 1) * m + a.min(m - 1)];
                    let v = (c(ci, cj) * (1.0 - tx) + c(ci + 1, cj) * tx) * (1.0 - ty)
                        + (c(ci, cj + 1) * (1.0 - tx) + c(ci + 1, cj + 1) * tx) * ty;
                    // The edges meet the neighbouring tiles at height 0.
                    h[at(i, j)] = if i == 0 || j == 0 || i == n || j == n {
                        0.0
                    } else {
                        v
                    };
                }
            }
        }
        "slopes" => {
            let p = &file.slopes;
            let slope = lerp(p.angle_deg, d).to_radians().tan();
            let top = (centre - p.platform / 2.0).max(0.0);
            for j in 0..=n {
                for i in 0..=n {
                    let rise = (centre - ring(i, j)).clamp(0.0, top);
                    h[at(i, j)] = tile.sign * slope * rise;
                }
            }
        }
        "stairs" => {
            let p = &file.stairs;
            let step = lerp(p.step_height, d);
            for j in 0..=n {
                for i in 0..=n {
                    let from_edge = centre - ring(i, j);
                    let steps = (from_edge / p.step_width).floor().max(0.0);
                    let max_steps = ((centre - p.platform / 2.0) / p.step_width)
                        .floor()
                        .max(0.0);
                    h[at(i, j)] = tile.sign * step * steps.min(max_steps);
                }
            }
        }
        "obstacles" => {
            let p = &file.obstacles;
            let height = lerp(p.height, d);
            for _ in 0..p.count {
                let w = lerp(p.size, uniform(rng));
                let l = lerp(p.size, uniform(rng));
                let x = uniform(rng) * (size - w);
                let y = uniform(rng) * (size - l);
                let z = if uniform(rng) < 0.5 { -height } else { height };
                for j in 0..=n {
                    for i in 0..=n {
                        let (px, py) = (i as f64 * res, j as f64 * res);
                        if px >= x && px <= x + w && py >= y && py <= y + l {
                            h[at(i, j)] = z;
                        }
                    }
                }
            }
            for j in 0..=n {
                for i in 0..=n {
                    if ring(i, j) <= p.platform / 2.0 || i == 0 || j == 0 || i == n || j == n {
                        h[at(i, j)] = 0.0;
                    }
                }
            }
        }
        _ => {}
    }
}

/// The grid as a rapier heightfield. parry's heightfield is y-up with rows along z; a
/// rotation of +90 degrees about x maps its y to our z and its z to our -y, so row k holds
/// the grid's y index `ny - 1 - k`.
fn heightfield_shape(g: &HeightGrid) -> rapier3d::geometry::SharedShape {
    use rapier3d::geometry::{Array2, HeightFieldFlags, SharedShape};
    use rapier3d::math::Vector;
    let mut data = vec![0.0f32; g.nx * g.ny];
    // Array2 is column-major: element (row, col) at row + col * nrows.
    for row in 0..g.ny {
        let iy = g.ny - 1 - row;
        for col in 0..g.nx {
            data[row + col * g.ny] = g.heights[iy * g.nx + col];
        }
    }
    let heights = Array2::new(g.ny, g.nx, data);
    let scale = Vector::new(
        ((g.nx - 1) as f64 * g.resolution) as f32,
        1.0,
        ((g.ny - 1) as f64 * g.resolution) as f32,
    );
    SharedShape::heightfield_with_flags(heights, scale, HeightFieldFlags::FIX_INTERNAL_EDGES)
}

/// The pose of the heightfield collider in the world (its centre, rotated to z-up).
pub fn heightfield_pose(g: &HeightGrid) -> rapier3d::math::Pose {
    use rapier3d::math::{Pose, Rotation, Vector};
    let cx = g.x0 + (g.nx - 1) as f64 * g.resolution / 2.0;
    let cy = g.y0 + (g.ny - 1) as f64 * g.resolution / 2.0;
    Pose::from_parts(
        Vector::new(cx as f32, cy as f32, 0.0),
        Rotation::from_axis_angle(Vector::X, std::f32::consts::FRAC_PI_2),
    )
}

/// Where a terrain argument points: a name under `terrains/` or a path.
pub fn resolve(root: &Path, arg: &str) -> Result<PathBuf> {
    let is_name = !arg.contains('/') && !arg.ends_with(".toml");
    let p = if is_name {
        root.join("terrains").join(format!("{arg}.toml"))
    } else {
        let p = PathBuf::from(arg);
        if p.is_absolute() || p.exists() {
            p
        } else {
            root.join(arg)
        }
    };
    if !p.is_file() {
        let known = list(root);
        return Err(anyhow!(
            "terrain `{arg}` not found ({}); terrains under {}: {}",
            p.display(),
            root.join("terrains").display(),
            if known.is_empty() {
                "none".into()
            } else {
                known.join(", ")
            }
        ));
    }
    Ok(p)
}

/// Terrain names under `<root>/terrains/`.
pub fn list(root: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(root.join("terrains"))
        .map(|d| {
            d.flatten()
                .filter_map(|e| {
                    let p = e.path();
                    (p.extension()? == "toml")
                        .then(|| p.file_stem()?.to_str().map(str::to_string))
                        .flatten()
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Reads and checks a terrain file; errors name the file, line and key.
pub fn load_file(path: &Path) -> Result<TerrainFile> {
    let (file, doc): (TerrainFile, Document) = Document::load(path)?;
    let t = &file.terrain;
    let mut errors = Vec::new();
    let mut check = |ok: bool, key: &[&str], msg: &str| {
        if !ok {
            errors.push(doc.error_at(key, msg));
        }
    };
    check(t.levels >= 1, &["terrain", "levels"], "must be at least 1");
    check(
        t.columns >= 1,
        &["terrain", "columns"],
        "must be at least 1",
    );
    check(
        t.tile_size > 0.0 && t.tile_size.is_finite(),
        &["terrain", "tile_size"],
        "must be a positive length (m)",
    );
    check(
        t.resolution > 0.0 && t.resolution <= t.tile_size / 4.0,
        &["terrain", "resolution"],
        "must be positive and at most a quarter of tile_size",
    );
    check(
        t.border >= 0.0 && t.border.is_finite(),
        &["terrain", "border"],
        "must be a length >= 0 (m)",
    );
    check(
        t.difficulty.iter().all(|d| (0.0..=1.0).contains(d)),
        &["terrain", "difficulty"],
        "difficulties lie in [0, 1]",
    );
    // The border surrounds the grid on every side, so it counts in both directions.
    let cells =
        |tiles: usize| (tiles as f64 * t.tile_size + 2.0 * t.border) / t.resolution.max(1e-6);
    check(
        cells(t.levels) * cells(t.columns) <= 2.0e7,
        &["terrain"],
        "the heightfield (tiles and border) would exceed 20 million cells: use fewer tiles, \
         a narrower border or a coarser resolution",
    );
    check_shapes(&file, &mut check);
    for (k, v) in &t.types {
        if !TYPES.contains(&k.as_str()) {
            errors.push(doc.error_at(
                &["terrain", "types", k],
                format!("unknown terrain type (known: {})", TYPES.join(", ")),
            ));
        } else if !(*v >= 0.0 && v.is_finite()) {
            errors.push(doc.error_at(&["terrain", "types", k], "a share must be >= 0"));
        }
    }
    if !t.types.values().any(|v| *v > 0.0) {
        errors.push(doc.error_at(
            &["terrain", "types"],
            "give at least one type a positive share",
        ));
    }
    let slope_ok = file
        .slopes
        .angle_deg
        .iter()
        .all(|a| (0.0..60.0).contains(a));
    if !slope_ok {
        errors.push(doc.error_at(&["slopes", "angle_deg"], "angles lie in [0, 60) degrees"));
    }
    if file.stairs.step_width <= t.resolution {
        errors.push(doc.error_at(
            &["stairs", "step_width"],
            "must be wider than one heightfield cell",
        ));
    }
    if file.obstacles.size[0] <= 0.0 || file.obstacles.size[1] < file.obstacles.size[0] {
        errors.push(doc.error_at(&["obstacles", "size"], "need 0 < min <= max (m)"));
    }
    if errors.is_empty() {
        Ok(file)
    } else {
        Err(Diagnostics(errors).into())
    }
}

/// The shapes' own numbers, for the types the file uses: heights a humanoid could meet,
/// platforms within a tile, a rough grid between the heightfield's cell and the tile.
fn check_shapes(file: &TerrainFile, check: &mut impl FnMut(bool, &[&str], &str)) {
    let t = &file.terrain;
    let range = |r: [f64; 2], max: f64| r.iter().all(|v| (0.0..=max).contains(v));
    let platform = |p: f64| (0.0..=t.tile_size).contains(&p);
    let (rough, stairs, obstacles) = (&file.rough, &file.stairs, &file.obstacles);
    // A type with no columns never reads its section (whose defaults may not fit a
    // small tile).
    let unused = |name: &str| t.types.get(name).is_none_or(|share| *share <= 0.0);
    let (no_rough, no_slopes) = (unused("rough"), unused("slopes"));
    let (no_stairs, no_obstacles) = (unused("stairs"), unused("obstacles"));
    check(
        no_rough || range(rough.height, 1.0),
        &["rough", "height"],
        "amplitudes lie in [0, 1] m",
    );
    check(
        no_rough || (0.0..=0.5).contains(&rough.step),
        &["rough", "step"],
        "must be a height quantum in [0, 0.5] m",
    );
    check(
        no_rough || (rough.cell >= t.resolution && rough.cell <= t.tile_size),
        &["rough", "cell"],
        "must lie between terrain.resolution and terrain.tile_size (m)",
    );
    check(
        no_slopes || platform(file.slopes.platform),
        &["slopes", "platform"],
        "must lie in [0, tile_size] (m)",
    );
    check(
        no_stairs || range(stairs.step_height, 1.0),
        &["stairs", "step_height"],
        "step heights lie in [0, 1] m",
    );
    check(
        no_stairs || (stairs.step_width.is_finite() && stairs.step_width <= t.tile_size),
        &["stairs", "step_width"],
        "must be at most tile_size (m)",
    );
    check(
        no_stairs || platform(stairs.platform),
        &["stairs", "platform"],
        "must lie in [0, tile_size] (m)",
    );
    check(
        no_obstacles || range(obstacles.height, 2.0),
        &["obstacles", "height"],
        "block heights lie in [0, 2] m",
    );
    check(
        no_obstacles || obstacles.count <= 10_000,
        &["obstacles", "count"],
        "at most 10000 blocks a tile",
    );
    check(
        no_obstacles || (obstacles.size[1].is_finite() && obstacles.size[1] <= t.tile_size),
        &["obstacles", "size"],
        "blocks are at most tile_size (m)",
    );
    check(
        no_obstacles || platform(obstacles.platform),
        &["obstacles", "platform"],
        "must lie in [0, tile_size] (m)",
    );
}

/// Loads and builds a terrain by name or path.
pub fn load(root: &Path, arg: &str, seed: u64) -> Result<Terrain> {
    let path = resolve(root, arg)?;
    let file = load_file(&path)?;
    Terrain::build(&file, seed)
}
