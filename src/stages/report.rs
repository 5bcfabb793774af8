//! `kind = "report"`: the experiment report (HWC-LoCo's tables and figures, training
//! curves, uncertainty-set distributions, retargeting quality) as one self-contained HTML
//! page and a Markdown summary, from the outputs of the stages it names.
//!
//! Outputs: `report.html`, `summary.md`, `filmstrip.svg` (the best walker on flat
//! ground, where an evaluation recorded one) and `metrics.json` (`plots`,
//! `empty_plots`: plots left out for want of data). `hwcpipe report PIPELINE` adds the run facts
//! (stage keys, cache status, run times), which are not content and so stay out of the
//! artifact.

use std::collections::BTreeMap;

use anyhow::Result;
use schemars::JsonSchema;
use serde::Deserialize;
use serde_json::json;

use crate::core::diag::Diagnostic;
use crate::core::value::Seg;
use crate::pipeline::stage::{InputDecl, InputKind, Params, Stage, StageCtx, StageKind};
use crate::report::{self, Comparison, Source};

pub struct ReportKind;

#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct ReportParams {
    #[serde(default = "default_title")]
    title: String,
    /// Stage outputs (`@stage`), in the order the page shows them.
    sources: Vec<String>,
    /// Families of training runs drawn side by side (mean and spread over seeds), each
    /// before the sources.
    #[serde(default)]
    compare: Vec<CompareParams>,
}

/// One comparison of training-run families (NFPO against PPO on one robot, say).
#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct CompareParams {
    /// The section's heading (the task or robot).
    title: String,
    /// Family name -> its training stages (`@stage`, one per seed).
    groups: BTreeMap<String, Vec<String>>,
}

fn default_title() -> String {
    "hwcpipe report".into()
}

struct ReportStage {
    p: ReportParams,
}

impl StageKind for ReportKind {
    fn schema(&self, generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        generator.subschema_for::<ReportParams>()
    }

    fn name(&self) -> &'static str {
        "report"
    }

    fn summary(&self) -> &'static str {
        "an HTML report (SVG plots, tables) and a Markdown summary of the named stages' outputs"
    }

    fn prepare(&self, params: &Params<'_>) -> Result<Box<dyn Stage>, Vec<Diagnostic>> {
        let p: ReportParams = params.decode()?;
        if p.sources.is_empty() {
            return Err(vec![params.error(
                &[Seg::Key("sources".into())],
                "name at least one stage output (`@stage`)",
            )]);
        }
        let mut errors = Vec::new();
        for (c, cmp) in p.compare.iter().enumerate() {
            let at = [
                Seg::Key("compare".into()),
                Seg::Index(c),
                Seg::Key("groups".into()),
            ];
            if cmp.groups.is_empty() {
                errors.push(params.error(&at, "name at least one family of runs"));
            }
            for (name, runs) in &cmp.groups {
                if runs.is_empty() {
                    let mut key = at.to_vec();
                    key.push(Seg::Key(name.clone()));
                    errors.push(params.error(&key, "name at least one run (`@stage`)"));
                }
            }
        }
        // A project file has none of the outputs a report reads (curves, metrics, tables).
        errors.extend(
            input_decls(&p)
                .into_iter()
                .filter(|d| !d.spec.starts_with('@'))
                .map(|d| {
                    params.error(
                        &d.key,
                        format!(
                            "`{}` is not a stage output: a report shows stages, as `@stage`",
                            d.spec
                        ),
                    )
                }),
        );
        if !errors.is_empty() {
            return Err(errors);
        }
        Ok(Box::new(ReportStage { p }))
    }
}

/// `@stage` or `@stage/sub` -> `stage`.
fn label(spec: &str) -> String {
    let s = spec.trim_start_matches('@');
    s.split('/').next().unwrap_or(s).to_string()
}

/// Every stage output the report reads, as an input: the sources (any stage), then each
/// comparison's runs (`compare[c].groups.<family>[r]`, training stages only, so a wrong
/// one is refused where it is written rather than missing its curves after the run).
fn input_decls(p: &ReportParams) -> Vec<InputDecl> {
    let sources = p.sources.iter().enumerate().map(|(i, s)| InputDecl {
        name: format!("source_{i}"),
        spec: s.clone(),
        key: vec![Seg::Key("sources".into()), Seg::Index(i)],
        kind: InputKind::Path,
        from: &[],
    });
    let runs = p.compare.iter().enumerate().flat_map(|(c, cmp)| {
        cmp.groups
            .iter()
            .enumerate()
            .flat_map(move |(g, (name, runs))| {
                runs.iter().enumerate().map(move |(r, s)| InputDecl {
                    name: run_input(c, g, r),
                    spec: s.clone(),
                    key: vec![
                        Seg::Key("compare".into()),
                        Seg::Index(c),
                        Seg::Key("groups".into()),
                        Seg::Key(name.clone()),
                        Seg::Index(r),
                    ],
                    kind: InputKind::Path,
                    from: &["train_policy"],
                })
            })
    });
    sources.chain(runs).collect()
}

/// The input name of run `r` of family `g` (in name order) of comparison `c`.
fn run_input(c: usize, g: usize, r: usize) -> String {
    format!("compare_{c}_{g}_{r}")
}

impl Stage for ReportStage {
    fn inputs(&self) -> Vec<InputDecl> {
        input_decls(&self.p)
    }

    fn run(&self, ctx: &StageCtx<'_>) -> Result<()> {
        let mut sources = Vec::new();
        for (i, s) in self.p.sources.iter().enumerate() {
            sources.push(Source {
                label: label(s),
                dir: ctx.input(&format!("source_{i}"))?.to_path_buf(),
            });
        }
        let mut comparisons = Vec::new();
        for (c, cmp) in self.p.compare.iter().enumerate() {
            let mut groups = Vec::new();
            for (g, (name, runs)) in cmp.groups.iter().enumerate() {
                let mut dirs = Vec::new();
                for (r, s) in runs.iter().enumerate() {
                    dirs.push(Source {
                        label: label(s),
                        dir: ctx.input(&run_input(c, g, r))?.to_path_buf(),
                    });
                }
                groups.push((name.clone(), dirs));
            }
            comparisons.push(Comparison {
                title: cmp.title.clone(),
                groups,
            });
        }
        let built = report::build(&self.p.title, &sources, &comparisons)?;
        let out = &ctx.out_dir;
        crate::core::files::write(out.join("report.html"), &built.html)?;
        crate::core::files::write(out.join("summary.md"), &built.markdown)?;
        // The walking controller's filmstrip on its own, for a README or a paper draft.
        if let Some(svg) = &built.filmstrip {
            crate::core::files::write(out.join("filmstrip.svg"), svg)?;
        }
        crate::core::files::write(
            out.join("metrics.json"),
            serde_json::to_string_pretty(&json!({
                "plots": built.plots,
                "empty_plots": built.empty.len(),
                "sources": sources.len(),
            }))?,
        )?;
        for t in &built.empty {
            ctx.log(&format!("left out (no data): {t}"));
        }
        ctx.log(&format!(
            "{} plots from {} sources",
            built.plots,
            sources.len()
        ));
        Ok(())
    }
}
