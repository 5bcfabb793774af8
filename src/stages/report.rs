//! `kind = "report"`: the experiment report (HWC-LoCo's tables and figures, training
//! curves, uncertainty-set distributions, retargeting quality) as one self-contained HTML
//! page and a Markdown summary, from the outputs of the stages it names.
//!
//! Outputs: `report.html`, `summary.md`, `filmstrip.svg` (the best walker on flat
//! ground, where an evaluation recorded one) and `metrics.json` (`plots`,
//! `empty_plots`: plots left out for want of data). `hwcpipe report PIPELINE` adds the run facts
//! (stage keys, cache status, run times), which are not content and so stay out of the
//! artifact.

use anyhow::Result;
use schemars::JsonSchema;
use serde::Deserialize;
use serde_json::json;

use crate::core::diag::Diagnostic;
use crate::core::value::Seg;
use crate::pipeline::stage::{InputDecl, InputKind, Params, Stage, StageCtx, StageKind};
use crate::report::{self, Source};

pub struct ReportKind;

#[derive(Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
struct ReportParams {
    #[serde(default = "default_title")]
    title: String,
    /// Stage outputs (`@stage`), in the order the page shows them.
    sources: Vec<String>,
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
        // A project file has none of the outputs a report reads (curves, metrics, tables).
        let not_outputs: Vec<Diagnostic> = p
            .sources
            .iter()
            .enumerate()
            .filter(|(_, s)| !s.starts_with('@'))
            .map(|(i, s)| {
                params.error(
                    &[Seg::Key("sources".into()), Seg::Index(i)],
                    format!("`{s}` is not a stage output: a report shows stages, as `@stage`"),
                )
            })
            .collect();
        if !not_outputs.is_empty() {
            return Err(not_outputs);
        }
        Ok(Box::new(ReportStage { p }))
    }
}

/// `@stage` or `@stage/sub` -> `stage`.
fn label(spec: &str) -> String {
    let s = spec.trim_start_matches('@');
    s.split('/').next().unwrap_or(s).to_string()
}

impl Stage for ReportStage {
    fn inputs(&self) -> Vec<InputDecl> {
        self.p
            .sources
            .iter()
            .enumerate()
            .map(|(i, s)| InputDecl {
                name: format!("source_{i}"),
                spec: s.clone(),
                key: vec![Seg::Key("sources".into()), Seg::Index(i)],
                kind: InputKind::Path,
                from: &[],
            })
            .collect()
    }

    fn run(&self, ctx: &StageCtx<'_>) -> Result<()> {
        let mut sources = Vec::new();
        for (i, s) in self.p.sources.iter().enumerate() {
            sources.push(Source {
                label: label(s),
                dir: ctx.input(&format!("source_{i}"))?.to_path_buf(),
            });
        }
        let built = report::build(&self.p.title, &sources)?;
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
