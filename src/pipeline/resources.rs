//! A stage's cluster resources (`[stages.<id>.resources]` over `[pipeline.resources]`):
//! where and how a stage runs, so outside its key.

use serde::Deserialize;

/// A stage's cluster resources, named as Snakemake's Slurm executor names them; each
/// becomes the sbatch option beside it. Unset: the cluster's default.
#[derive(Clone, Debug, Default, PartialEq, Deserialize, serde::Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Resources {
    /// CPUs of the job's task (`--cpus-per-task`); the stage uses that many threads.
    #[schemars(range(min = 1))]
    pub cpus_per_task: Option<u32>,
    /// Memory in MB (`--mem`).
    #[schemars(range(min = 1))]
    pub mem_mb: Option<u64>,
    /// Wall-time limit in minutes (`--time`); a job past it is a failed stage that
    /// resumes from its checkpoint on the next run.
    #[schemars(range(min = 1))]
    pub runtime: Option<u64>,
    /// `--partition`.
    pub slurm_partition: Option<String>,
    /// `--account`.
    pub slurm_account: Option<String>,
    /// GPUs (`--gpus`).
    #[schemars(range(min = 0))]
    pub gpu: Option<u32>,
    /// Node features (`--constraint`).
    pub constraint: Option<String>,
}

impl Resources {
    /// These settings, the unset ones taken from `base`.
    pub fn over(self, base: &Resources) -> Resources {
        Resources {
            cpus_per_task: self.cpus_per_task.or(base.cpus_per_task),
            mem_mb: self.mem_mb.or(base.mem_mb),
            runtime: self.runtime.or(base.runtime),
            slurm_partition: self.slurm_partition.or(base.slurm_partition.clone()),
            slurm_account: self.slurm_account.or(base.slurm_account.clone()),
            gpu: self.gpu.or(base.gpu),
            constraint: self.constraint.or(base.constraint.clone()),
        }
    }
}
