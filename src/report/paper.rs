//! The paper's own figures for the cells the report prints, so that every measured cell
//! stands beside the number it is judged by. HWC-LoCo (Lin et al., preprint) Table 2 (H1,
//! 3 seeds x 1000 envs x 12 s) and Table 3, the goal-tracking policy and the full
//! hierarchy; means only (the paper's spreads are all under 1.3 points).

/// One method's row of Table 2 at one speed: per terrain, success (%), goal tracking
/// (r_T per step) and human-likeness (MSE).
pub struct Table2Row {
    pub method: &'static str,
    pub speed: &'static str,
    pub cells: [(&'static str, [f64; 3]); 4],
}

pub const TABLE2: [Table2Row; 4] = [
    Table2Row {
        method: "goal-tracking policy",
        speed: "low",
        cells: [
            ("flat", [99.97, 1.33, 1.39]),
            ("obstacles", [99.60, 1.32, 1.39]),
            ("slopes", [99.90, 1.31, 1.40]),
            ("stairs", [96.60, 1.31, 1.40]),
        ],
    },
    Table2Row {
        method: "HWC-LoCo",
        speed: "low",
        cells: [
            ("flat", [100.0, 1.28, 1.41]),
            ("obstacles", [100.0, 1.28, 1.40]),
            ("slopes", [100.0, 1.22, 1.41]),
            ("stairs", [99.98, 1.19, 1.41]),
        ],
    },
    Table2Row {
        method: "goal-tracking policy",
        speed: "high",
        cells: [
            ("flat", [99.95, 1.14, 1.40]),
            ("obstacles", [99.20, 1.13, 1.42]),
            ("slopes", [98.51, 1.13, 1.41]),
            ("stairs", [72.60, 1.11, 1.43]),
        ],
    },
    Table2Row {
        method: "HWC-LoCo",
        speed: "high",
        cells: [
            ("flat", [100.0, 1.13, 1.41]),
            ("obstacles", [99.92, 1.12, 1.42]),
            ("slopes", [100.0, 1.14, 1.42]),
            ("stairs", [88.72, 0.99, 1.45]),
        ],
    },
];

/// Table 3: stability retention (%) under impulse pushes while standing.
pub const TABLE3: [(&str, [(&str, f64); 4]); 2] = [
    (
        "goal-tracking policy",
        [
            ("front", 94.97),
            ("back", 95.15),
            ("side", 77.32),
            ("spin", 88.99),
        ],
    ),
    (
        "HWC-LoCo",
        [
            ("front", 99.13),
            ("back", 99.40),
            ("side", 97.90),
            ("spin", 96.64),
        ],
    ),
];

/// The paper's (success, goal tracking, human-like) for `method` at `speed` on `terrain`.
pub fn table2(method: &str, speed: &str, terrain: &str) -> Option<[f64; 3]> {
    let row = TABLE2
        .iter()
        .find(|r| r.method == method && r.speed == speed)?;
    row.cells.iter().find(|(t, _)| *t == terrain).map(|c| c.1)
}

/// The paper's methods with a Table 2 row at `speed`.
pub fn table2_methods(speed: &str) -> Vec<&'static str> {
    TABLE2
        .iter()
        .filter(|r| r.speed == speed)
        .map(|r| r.method)
        .collect()
}

/// The paper's retention (%) for `method` under the push `direction`.
pub fn table3(method: &str, direction: &str) -> Option<f64> {
    let (_, row) = TABLE3.iter().find(|(m, _)| *m == method)?;
    row.iter().find(|(d, _)| *d == direction).map(|c| c.1)
}
