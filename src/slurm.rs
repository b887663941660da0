//! `--slurm N`: the sbatch scripts that run a sweep or a tuning study as a Slurm job array
//! of N tasks (each `--shard auto`, requeued if preempted: pgrl checkpoints on SIGTERM and
//! the requeued task continues where it stopped), plus a report job that runs once every
//! task has succeeded (`--dependency=afterok`).

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

/// What the scripts run: `pgrl <command> <target> --out <dir> ...`.
pub struct ArrayJob<'a> {
    /// `sweep` or `tune`.
    pub command: &'a str,
    /// The study's name (the job's name).
    pub name: &'a str,
    /// The sweep or search file (or an existing study's directory).
    pub target: &'a Path,
    /// The study directory, shared by every task.
    pub dir: &'a Path,
    pub tasks: usize,
    pub cpus_per_task: usize,
}

/// The scripts written: the array job, the report job and `submit.sh`, which submits both.
pub struct Scripts {
    pub array: PathBuf,
    pub report: PathBuf,
    pub submit: PathBuf,
}

/// Writes the scripts into `<dir>/slurm/`. Paths in them are absolute, so they can be
/// submitted from anywhere on a cluster where the directory is shared.
pub fn write(job: &ArrayJob) -> Result<Scripts> {
    if job.tasks == 0 {
        bail!("--slurm: needs at least 1 task");
    }
    let absolute = |p: &Path| -> Result<PathBuf> {
        std::path::absolute(p).with_context(|| format!("cannot resolve {}", p.display()))
    };
    let exe = std::env::current_exe().context("cannot find the pgrl executable")?;
    let dir = absolute(job.dir)?;
    let target = absolute(job.target)?;
    let slurm = dir.join("slurm");
    std::fs::create_dir_all(&slurm)
        .with_context(|| format!("cannot create {}", slurm.display()))?;
    let q = |p: &Path| shell_quote(&p.to_string_lossy());
    let header = |name: &str, output: &str, extra: &str| {
        format!(
            "#!/bin/bash\n#SBATCH --job-name={name}\n#SBATCH --output={out}/{output}\n#SBATCH --open-mode=append\n{extra}set -euo pipefail\n",
            out = slurm.display()
        )
    };
    let array_header = header(
        &format!("pgrl-{}", job.name),
        "%x-%A_%a.out",
        &format!(
            "#SBATCH --array=0-{}\n#SBATCH --cpus-per-task={}\n#SBATCH --requeue\n#SBATCH --signal=TERM@120\n",
            job.tasks - 1,
            job.cpus_per_task
        ),
    );
    let array_body = format!(
        r#"# Each task takes its share (--shard auto reads SLURM_ARRAY_TASK_ID / _COUNT). pgrl runs
# as a job step, so SIGTERM reaches it — on preemption, from `scancel --signal=TERM`, or 2
# minutes before the time limit (--signal above) — and it checkpoints and exits 143. The
# task then puts itself back in the queue (a requeued task is not a failed one, so the
# report's afterok dependency still holds), and the requeued task continues exactly.
set +e
srun --ntasks=1 {} {} {} --out {} --shard auto --jobs "${{SLURM_CPUS_PER_TASK:-1}}" --quiet
status=$?
if [ "$status" -eq 143 ] || [ "$status" -eq 130 ]; then
  echo "pgrl stopped by a signal (exit $status), checkpoints written: requeueing ${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}"
  scontrol requeue "${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}"
fi
exit "$status"
"#,
        q(&exe),
        job.command,
        q(&target),
        q(&dir),
    );
    let array_text = array_header + &array_body;

    let report_text = format!(
        "{}exec {} {} {} --report\n",
        header(
            &format!("pgrl-{}-report", job.name),
            "%x-%j.out",
            "#SBATCH --cpus-per-task=1\n"
        ),
        q(&exe),
        job.command,
        q(&dir),
    );
    let scripts = Scripts {
        array: slurm.join(format!("{}-array.sbatch", job.command)),
        report: slurm.join(format!("{}-report.sbatch", job.command)),
        submit: slurm.join("submit.sh"),
    };
    let submit_text = format!(
        "#!/bin/bash\n# Submits the array and, after all of its tasks succeeded, the report.\nset -euo pipefail\narray=$(sbatch --parsable {})\nreport=$(sbatch --parsable --dependency=afterok:\"${{array%%;*}}\" {})\necho \"submitted array job $array and report job $report\"\n",
        q(&scripts.array),
        q(&scripts.report)
    );
    for (path, text) in [
        (&scripts.array, array_text),
        (&scripts.report, report_text),
        (&scripts.submit, submit_text),
    ] {
        crate::util::write_atomic(path, text.as_bytes())?;
        set_executable(path)?;
    }
    Ok(scripts)
}

/// [`write`], then says what was written and how to submit it.
pub fn write_and_show(job: &ArrayJob) -> Result<()> {
    let scripts = write(job)?;
    println!(
        "wrote {}\n      {}\nsubmit both with: {}",
        scripts.array.display(),
        scripts.report.display(),
        scripts.submit.display()
    );
    Ok(())
}

fn set_executable(path: &Path) -> Result<()> {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755))
        .with_context(|| format!("cannot make {} executable", path.display()))
}

/// A word for bash: as is when it is plainly safe, else in single quotes.
fn shell_quote(s: &str) -> String {
    let plain = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,@".contains(c));
    if plain {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quoting() {
        assert_eq!(shell_quote("/a/b-c.json"), "/a/b-c.json");
        assert_eq!(shell_quote("a b"), "'a b'");
        assert_eq!(shell_quote("it's"), "'it'\\''s'");
    }
}
