//! Which part of a sweep or tuning study this process trains: `I/N`, or `auto`, read from
//! the environment a cluster scheduler sets for each task of an array job.

/// `I/N`: this process takes the points (or trials) with index ≡ I (mod N).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    pub fn is_all(self) -> bool {
        self.count == 1
    }

    /// Whether item `i` is this shard's.
    pub fn owns(self, i: usize) -> bool {
        i % self.count == self.index
    }

    /// The shard of this task of a job array, from the variables the scheduler sets:
    /// Slurm's `SLURM_ARRAY_TASK_ID` / `_COUNT` (with `_MIN` and `_STEP`, so `--array=1-4`
    /// or `0-10:2` work), or a Kubernetes Indexed Job's `JOB_COMPLETION_INDEX` with the
    /// count in `PGRL_SHARD_COUNT` (Kubernetes does not export `.spec.completions`).
    pub fn from_environment(var: impl Fn(&str) -> Option<String>) -> Result<Self, String> {
        let number = |name: &str| -> Result<Option<usize>, String> {
            match var(name) {
                None => Ok(None),
                Some(v) => v
                    .trim()
                    .parse()
                    .map(Some)
                    .map_err(|_| format!("--shard auto: {name}={v:?} is not a number")),
            }
        };
        if let Some(id) = number("SLURM_ARRAY_TASK_ID")? {
            let count = number("SLURM_ARRAY_TASK_COUNT")?.ok_or(
                "--shard auto: SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not",
            )?;
            let min = number("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let step = number("SLURM_ARRAY_TASK_STEP")?.unwrap_or(1).max(1);
            let offset = id.checked_sub(min).ok_or_else(|| {
                format!(
                    "--shard auto: SLURM_ARRAY_TASK_ID {id} is below SLURM_ARRAY_TASK_MIN {min}"
                )
            })?;
            return Self::checked(offset / step, count, "SLURM_ARRAY_TASK_ID");
        }
        if let Some(index) = number("JOB_COMPLETION_INDEX")? {
            let count = number("PGRL_SHARD_COUNT")?.ok_or(
                "--shard auto: JOB_COMPLETION_INDEX is set; set PGRL_SHARD_COUNT to the Job's completions too",
            )?;
            return Self::checked(index, count, "JOB_COMPLETION_INDEX");
        }
        Err("--shard auto: not in a job array (no SLURM_ARRAY_TASK_ID or JOB_COMPLETION_INDEX in the environment)".into())
    }

    fn checked(index: usize, count: usize, source: &str) -> Result<Self, String> {
        if count == 0 || index >= count {
            return Err(format!(
                "--shard auto: {source} gives shard {index} of {count}; need 0 <= I < N"
            ));
        }
        Ok(Self { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// `--shard` as given: `I/N`, or `auto`, resolved when the command runs (so that a missing
/// variable is reported in pgrl's one-line form).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShardArg {
    Fixed(Shard),
    Auto,
}

impl ShardArg {
    pub fn resolve(self) -> anyhow::Result<Shard> {
        match self {
            ShardArg::Fixed(s) => Ok(s),
            ShardArg::Auto => Shard::from_environment(|name| std::env::var(name).ok())
                .map_err(|e| crate::error::Refused(e).into()),
        }
    }
}

impl std::str::FromStr for ShardArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s.trim() == "auto" {
            Ok(ShardArg::Auto)
        } else {
            s.parse().map(ShardArg::Fixed)
        }
    }
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| format!("expected I/N (e.g. 0/4) or auto, got {s:?}"))?;
        let index: usize = i
            .trim()
            .parse()
            .map_err(|_| format!("bad shard index {i:?}"))?;
        let count: usize = n
            .trim()
            .parse()
            .map_err(|_| format!("bad shard count {n:?}"))?;
        if count == 0 || index >= count {
            return Err(format!("shard {index}/{count}: need 0 <= I < N"));
        }
        Ok(Self { index, count })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |name| {
            vars.iter()
                .find(|(k, _)| *k == name)
                .map(|(_, v)| v.to_string())
        }
    }

    #[test]
    fn explicit_shards_are_checked() {
        assert!("3/3".parse::<Shard>().is_err());
        assert!("1/0".parse::<Shard>().is_err());
        assert!("x".parse::<Shard>().is_err());
        let s: Shard = "1/3".parse().unwrap();
        assert_eq!((s.index, s.count), (1, 3));
        assert!(s.owns(4) && !s.owns(3));
    }

    #[test]
    fn slurm_arrays_of_any_range() {
        let s = Shard::from_environment(env(&[
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ]))
        .unwrap();
        assert_eq!(s, Shard { index: 2, count: 3 });
        // --array=1-4
        let s = Shard::from_environment(env(&[
            ("SLURM_ARRAY_TASK_ID", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
        ]))
        .unwrap();
        assert_eq!(s, Shard { index: 0, count: 4 });
        // --array=0-10:5 is tasks 0, 5, 10
        let s = Shard::from_environment(env(&[
            ("SLURM_ARRAY_TASK_ID", "10"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_STEP", "5"),
        ]))
        .unwrap();
        assert_eq!(s, Shard { index: 2, count: 3 });
        let e = Shard::from_environment(env(&[("SLURM_ARRAY_TASK_ID", "1")])).unwrap_err();
        assert!(e.contains("SLURM_ARRAY_TASK_COUNT"), "{e}");
    }

    #[test]
    fn kubernetes_indexed_jobs_and_no_array() {
        let s = Shard::from_environment(env(&[
            ("JOB_COMPLETION_INDEX", "1"),
            ("PGRL_SHARD_COUNT", "2"),
        ]))
        .unwrap();
        assert_eq!(s, Shard { index: 1, count: 2 });
        let e = Shard::from_environment(env(&[("JOB_COMPLETION_INDEX", "1")])).unwrap_err();
        assert!(e.contains("PGRL_SHARD_COUNT"), "{e}");
        let e = Shard::from_environment(env(&[
            ("JOB_COMPLETION_INDEX", "2"),
            ("PGRL_SHARD_COUNT", "2"),
        ]))
        .unwrap_err();
        assert!(e.contains("0 <= I < N"), "{e}");
        assert!(Shard::from_environment(env(&[])).is_err());
    }
}
