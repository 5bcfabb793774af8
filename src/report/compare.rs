//! Families of training runs side by side (NFPO's flow against Gaussian PPO, say): per
//! family, the mean of its runs' curves with the min-max band over seeds, and a table of
//! the final figures with their spread and the samples each run took to start walking.

use std::fmt::Write as _;

use anyhow::{Context, Result};

use super::plots::{self, Band};
use super::source::{Source, flat_metrics, read_csv};

/// One comparison: named families, each the training runs (one per seed) of one recipe.
pub struct Comparison {
    pub title: String,
    pub groups: Vec<(String, Vec<Source>)>,
}

/// A run counts as walking once its tracking ratio (the share of the commanded velocity it
/// achieves, `curves.csv`) passes this, smoothed over `SMOOTH` iterations, ...
pub const WALKING_TRACKING: f64 = 0.5;
/// ... while at most this share of its episodes end in a fall: in the first iterations a
/// policy that topples forward within a second "tracks" the command for that second
/// (tracking ratio ~1.1 at a fall rate of 1.0).
pub const WALKING_FALLS: f64 = 0.5;
/// Iterations of the trailing mean that smooths the per-iteration curves (few episodes
/// end in one iteration).
pub const SMOOTH: usize = 10;

/// The curves drawn per comparison (column, title).
const CURVES: &[(&str, &str)] = &[
    ("tracking_ratio", "velocity tracking ratio"),
    ("task_reward", "task reward r_T (per step)"),
    ("fall_rate", "fall rate"),
    ("episode_s", "episode length (s)"),
];

/// Where `walks` reads its figures: in `CURVES` ...
const TRACKING_CURVE: usize = 0;
const FALLS_CURVE: usize = 2;
/// ... and in `FINALS`.
const TRACKING_FINAL: usize = 0;
const FALLS_FINAL: usize = 1;

/// The final figures in the table (metrics.json key, heading): means over the last tenth
/// of each run's iterations.
const FINALS: &[(&str, &str)] = &[
    ("final_tracking_ratio", "final tracking ratio"),
    ("final_fall_rate", "final fall rate"),
    ("final_task_reward", "final task reward"),
    ("final_reward", "final total reward"),
    ("final_episode_s", "final episode (s)"),
];

/// One run's smoothed curves and its figures.
struct Run {
    samples: Vec<f64>,
    smoothed: Vec<Vec<f64>>,
    finals: Vec<f64>,
    /// Samples until the run first walked (`walks`, on the smoothed curves).
    first_walking: Option<f64>,
}

/// A comparison's plots and table, for the page to lay out.
pub struct Compared {
    /// (title, SVG) per curve that some run measured.
    pub plots: Vec<(String, Option<String>)>,
    /// The families' final figures, as a Markdown table.
    pub table: String,
}

/// What the plots show, for the line above them.
pub fn note() -> String {
    format!(
        "Each line is the mean over a family's runs (one per seed), its band the lowest to \
         the highest run, every curve a trailing mean over {SMOOTH} iterations. A run walks \
         once its tracking ratio reaches {WALKING_TRACKING} while at most {WALKING_FALLS} of \
         its episodes end in a fall, judged from its {SMOOTH}th iteration on."
    )
}

/// Reads every run of `cmp` and draws its families side by side.
pub fn section(cmp: &Comparison) -> Result<Compared> {
    let mut groups = Vec::new();
    for (name, sources) in &cmp.groups {
        let runs = sources
            .iter()
            .map(|s| {
                read_run(s)
                    .with_context(|| format!("compared run {} ({})", s.label, s.dir.display()))
            })
            .collect::<Result<Vec<_>>>()?;
        groups.push((name.as_str(), runs));
    }
    let mut plots = Vec::new();
    for (c, (_, title)) in CURVES.iter().enumerate() {
        let bands: Vec<Band> = groups
            .iter()
            .map(|(name, runs)| Band {
                name: name.to_string(),
                points: spread(runs, c),
            })
            .collect();
        // A curve no run measured (no episode ended, say) is not a plot.
        if bands.iter().all(|b| b.points.iter().all(|p| p.1.is_nan())) {
            continue;
        }
        let full = format!("{}: {title}", cmp.title);
        let svg = plots::bands(&full, "samples", &bands)?;
        plots.push((full, svg));
    }
    Ok(Compared {
        plots,
        table: finals_table(&groups),
    })
}

fn read_run(s: &Source) -> Result<Run> {
    let table = read_csv(&s.dir.join("curves.csv"))?;
    let samples = table
        .get("samples")
        .cloned()
        .context("curves.csv has no `samples` column: not a training run")?;
    let smoothed: Vec<Vec<f64>> = CURVES
        .iter()
        .map(|(col, _)| {
            let ys = table.get(*col).cloned().unwrap_or_default();
            trailing_mean(&ys, SMOOTH)
        })
        .collect();
    let first_walking = first_walking(&smoothed[TRACKING_CURVE], &smoothed[FALLS_CURVE], &samples);
    let m = flat_metrics(&s.dir)?;
    let finals = FINALS
        .iter()
        .map(|(k, _)| m.get(*k).copied().unwrap_or(f64::NAN))
        .collect();
    Ok(Run {
        samples,
        smoothed,
        finals,
        first_walking,
    })
}

/// Whether a tracking ratio at a fall rate is walking (a fall rate not measured does not
/// count against it).
fn walks(tracking: f64, fall_rate: f64) -> bool {
    tracking >= WALKING_TRACKING && (fall_rate.is_nan() || fall_rate <= WALKING_FALLS)
}

/// The samples at which the smoothed curves first show walking, judged from the first
/// full window of `SMOOTH` iterations on (the first rows average a few episodes: in
/// G1's first two, 8 that timed out and 416 falls).
fn first_walking(tracking: &[f64], falls: &[f64], samples: &[f64]) -> Option<f64> {
    let fall = |i: usize| falls.get(i).copied().unwrap_or(f64::NAN);
    (SMOOTH - 1..tracking.len().min(samples.len()))
        .find(|&i| walks(tracking[i], fall(i)))
        .map(|i| samples[i])
}

/// The mean of the finite values among the last `window` (NaN where there are none).
fn trailing_mean(ys: &[f64], window: usize) -> Vec<f64> {
    (0..ys.len())
        .map(|i| {
            let w: Vec<f64> = ys[i.saturating_sub(window - 1)..=i]
                .iter()
                .copied()
                .filter(|y| y.is_finite())
                .collect();
            if w.is_empty() {
                f64::NAN
            } else {
                w.iter().sum::<f64>() / w.len() as f64
            }
        })
        .collect()
}

/// Per iteration of the shortest run: (samples, mean, min, max) of curve `c` over the runs
/// with a finite value there.
fn spread(runs: &[Run], c: usize) -> Vec<(f64, f64, f64, f64)> {
    let n = runs.iter().map(|r| r.samples.len()).min().unwrap_or(0);
    (0..n)
        .map(|i| {
            let v: Vec<f64> = runs
                .iter()
                .map(|r| r.smoothed[c][i])
                .filter(|y| y.is_finite())
                .collect();
            let x = runs[0].samples[i];
            if v.is_empty() {
                return (x, f64::NAN, f64::NAN, f64::NAN);
            }
            let (mean, _) = mean_sd(&v);
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (x, mean, lo, hi)
        })
        .collect()
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}

/// The families' final figures (mean +- sd over runs) and samples to first walking.
fn finals_table(groups: &[(&str, Vec<Run>)]) -> String {
    let mut t = String::from("| family | runs | walking at the end |");
    for (_, h) in FINALS {
        let _ = write!(t, " {h} |");
    }
    t.push_str(" samples to first walking (mean of those that did) |\n|---|---:|---:|");
    t.push_str(&"---:|".repeat(FINALS.len() + 1));
    t.push('\n');
    for (name, runs) in groups {
        let walking = runs
            .iter()
            .filter(|r| walks(r.finals[TRACKING_FINAL], r.finals[FALLS_FINAL]))
            .count();
        let _ = write!(t, "| {name} | {} | {walking} |", runs.len());
        for f in 0..FINALS.len() {
            let v: Vec<f64> = runs
                .iter()
                .map(|r| r.finals[f])
                .filter(|v| v.is_finite())
                .collect();
            if v.is_empty() {
                t.push_str(" — |");
            } else {
                let (m, sd) = mean_sd(&v);
                let _ = write!(t, " {m:.3} ± {sd:.3} |");
            }
        }
        let reached: Vec<f64> = runs.iter().filter_map(|r| r.first_walking).collect();
        if reached.is_empty() {
            let _ = writeln!(t, " none of {} |", runs.len());
        } else {
            let (m, _) = mean_sd(&reached);
            let _ = writeln!(
                t,
                " {:.2} M ({} of {}) |",
                m / 1e6,
                reached.len(),
                runs.len()
            );
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_trailing_mean_skips_gaps_and_starts_short() {
        let y = trailing_mean(&[1.0, f64::NAN, 3.0, 5.0], 2);
        assert_eq!(y[0], 1.0);
        assert_eq!(y[1], 1.0);
        assert_eq!(y[2], 3.0);
        assert_eq!(y[3], 4.0);
    }

    fn run(tracking: &[f64], last: f64) -> Run {
        let samples: Vec<f64> = (1..=tracking.len()).map(|i| 1e6 * i as f64).collect();
        let smoothed = CURVES
            .iter()
            .enumerate()
            .map(|(c, _)| {
                if c == 0 {
                    tracking.to_vec()
                } else {
                    vec![f64::NAN; tracking.len()]
                }
            })
            .collect();
        let mut finals = vec![f64::NAN; FINALS.len()];
        finals[0] = last;
        let first_walking = first_walking(tracking, &[], &samples);
        Run {
            samples,
            smoothed,
            finals,
            first_walking,
        }
    }

    #[test]
    fn the_band_spans_the_runs_and_the_table_counts_walkers() {
        let runs = vec![run(&[0.1, 0.6, 0.9], 0.9), run(&[0.0, 0.2, 0.3], 0.3)];
        let s = spread(&runs, 0);
        assert_eq!(s[1], (2e6, 0.4, 0.2, 0.6));
        // A curve no run measured has no band there.
        assert!(spread(&runs, 1)[0].1.is_nan());
        // Walking is judged from the first full smoothing window on: runs of 12 rows,
        // one walking from its 11th.
        let mut walker = vec![0.1; SMOOTH];
        walker.extend([0.6, 0.9]);
        let long = vec![run(&walker, 0.9), run(&[0.2; SMOOTH + 2], 0.3)];
        let t = finals_table(&[("flow", long)]);
        let row = t.lines().nth(2).unwrap();
        assert!(row.starts_with("| flow | 2 | 1 | 0.600 ± 0.424 |"), "{row}");
        assert!(row.ends_with(" 11.00 M (1 of 2) |"), "{row}");
    }

    #[test]
    fn toppling_forward_at_the_start_is_not_walking() {
        // G1's Gaussian in its first iterations: every episode a fall within a second,
        // tracking ratio above 1; then it walks.
        let mut tracking = vec![1.1; SMOOTH];
        tracking.extend([0.3, 0.6, 0.7]);
        let mut falls = vec![1.0; SMOOTH];
        falls.extend([0.2, 0.1, f64::NAN]);
        let samples: Vec<f64> = (1..=tracking.len()).map(|i| i as f64).collect();
        let walked = SMOOTH as f64 + 2.0;
        assert_eq!(first_walking(&tracking, &falls, &samples), Some(walked));
        assert!(!walks(0.9, 0.6));
        assert!(walks(0.5, 0.5));
        // Where no fall rate was measured, the tracking ratio decides, from the first
        // full window on.
        assert_eq!(first_walking(&tracking, &[], &samples), Some(SMOOTH as f64));
        // A run shorter than one window is not judged.
        assert_eq!(first_walking(&[0.9; 3], &[0.0; 3], &[1.0, 2.0, 3.0]), None);
    }

    #[test]
    fn walks_reads_the_tracking_and_fall_columns() {
        assert_eq!(CURVES[TRACKING_CURVE].0, "tracking_ratio");
        assert_eq!(CURVES[FALLS_CURVE].0, "fall_rate");
        assert_eq!(FINALS[TRACKING_FINAL].0, "final_tracking_ratio");
        assert_eq!(FINALS[FALLS_FINAL].0, "final_fall_rate");
    }
}
