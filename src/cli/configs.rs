//! `pgrl configs`: the configs, gridworlds, sweeps and search files shipped inside the binary (any of
//! them can be given where a file is expected, e.g. `pgrl train --config tuned/cartpole-reinforce`).

use crate::shipped::FILES;
use anyhow::Result;
use clap::Args;

#[derive(Debug, Args)]
pub struct ConfigsArgs {
    /// Print this shipped file's contents instead of the list (e.g. tuned/cartpole-reinforce).
    #[arg(long)]
    pub show: Option<String>,
}

pub fn run(args: ConfigsArgs) -> Result<i32> {
    if let Some(name) = args.show {
        let Some(text) = crate::shipped::get(std::path::Path::new(&name)) else {
            return Err(crate::error::Refused(format!(
                "--show: no shipped file {name:?} (pgrl configs lists them)"
            ))
            .into());
        };
        print!("{text}");
        return Ok(0);
    }
    for (path, text) in FILES {
        let name = path
            .strip_prefix("configs/")
            .unwrap_or(path)
            .trim_end_matches(".json");
        let value: serde_json::Value = serde_json::from_str(text).unwrap_or_default();
        let kind = if name.starts_with("envs/") {
            "gridworld"
        } else if name.starts_with("sweeps/") {
            "sweep"
        } else if name.starts_with("tune/") {
            "search"
        } else {
            "config"
        };
        let description = value["description"].as_str().unwrap_or("");
        let short: String = description.chars().take(90).collect();
        let more = if description.chars().count() > 90 {
            "…"
        } else {
            ""
        };
        println!("{name:<48} {kind:<9} {short}{more}");
    }
    Ok(0)
}
