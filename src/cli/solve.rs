//! `pgrl solve cat-monsters`: the exact solution, the yardstick for learning curves.

use crate::solve::solve_cat_monsters;
use clap::{Args, ValueEnum};

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Tabular {
    CatMonsters,
}

#[derive(Debug, Args)]
pub struct SolveArgs {
    /// The tabular task to solve.
    pub task: Tabular,
    /// Print the solution as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: SolveArgs) -> anyhow::Result<i32> {
    let solution = match args.task {
        Tabular::CatMonsters => solve_cat_monsters(1e-12),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&solution)?);
    } else {
        print!("{}", solution.render());
    }
    Ok(0)
}
