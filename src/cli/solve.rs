//! `pgrl solve TASK`: the exact solution of a gridworld, the yardstick for learning curves.
//! TASK is a built-in (`cat-monsters`) or a gridworld file (`configs/envs/*.json`).

use crate::env::GridWorld;
use crate::env::cat_monsters::GridModel;
use crate::env::grid_solution::solve;
use crate::error::Refused;
use anyhow::Result;
use clap::Args;
use std::path::Path;

/// Built-in tabular tasks `pgrl solve` accepts by name.
pub const BUILT_IN: [&str; 1] = ["cat-monsters"];

#[derive(Debug, Args)]
pub struct SolveArgs {
    /// A built-in tabular task (cat-monsters) or a gridworld file (e.g.
    /// configs/envs/frozenlake-8x8.json).
    pub task: String,
    /// Print the solution as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The world `task` names: a built-in name first, else a file path.
pub fn load_task(task: &str) -> Result<GridWorld> {
    match task {
        "cat-monsters" => Ok(GridModel::world().clone()),
        path if Path::new(path).exists() => {
            GridWorld::from_file(path).map_err(|e| Refused(format!("{e:#}")).into())
        }
        // A gridworld shipped in the binary (`pgrl configs`), e.g. envs/frozenlake-8x8.
        name if crate::shipped::get(Path::new(name)).is_some() => {
            let (path, text) = crate::shipped::read(Path::new(name))?;
            GridWorld::from_json_str(&text, &path.display().to_string())
                .map_err(|e| Refused(format!("{e:#}")).into())
        }
        other => Err(Refused(format!(
            "\"{other}\" is neither a built-in tabular task ({}) nor a gridworld file",
            BUILT_IN.join(", ")
        ))
        .into()),
    }
}

pub fn run(args: SolveArgs) -> Result<i32> {
    let world = load_task(&args.task)?;
    let solution = solve(&world, 1e-12)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&solution)?);
    } else {
        print!("{}", solution.render());
    }
    Ok(0)
}
