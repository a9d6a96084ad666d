//! `crt-corrupt`: the corruption engine on image files.
//!
//! One image:  `crt-corrupt --corruption SPEC [--seed N] [--episode E] [--step S] IN.png OUT.png`
//! A sequence: `crt-corrupt --corruption SPEC [--seed N] [--variants K] IN_DIR OUT_DIR`
//! A paired training set: `crt-corrupt --pairs --corruption SPEC [--seed N] CLEAN_SET OUT`
//! The catalog: `crt-corrupt --list` (or `--list-specs`, one spec per line, for scripts).
//!
//! The draws are the ones corrupt-node makes for the same (seed, episode, step, camera), so a
//! training pair built here is exactly what the live pipeline would have shown the policy.
//! Paired training sets come from `--pairs` only ([`pairs`] defines their format).

mod args;
mod catalog;
mod clean_set;
mod directory;
mod files;
mod pairs;

use anyhow::Result;
use clap::Parser;

use args::Args;

fn main() -> Result<()> {
    let args = Args::parse();
    if args.list {
        print!("{}", catalog::table());
        return Ok(());
    }
    if args.list_specs {
        for spec in catalog::every_spec() {
            println!("{spec}");
        }
        return Ok(());
    }
    let job = args.job()?;
    if args.pairs {
        let summary = pairs::write_pairs(&job)?;
        eprintln!(
            "wrote {} pairs ({} episodes, spec {}, seed {}) and {}",
            summary.pairs,
            summary.episodes,
            job.spec,
            job.seed,
            summary.manifest.display()
        );
    } else if job.input.is_dir() {
        let summary = directory::corrupt_directory(&job)?;
        eprintln!(
            "wrote {} corrupted frames ({} clean x {} variants) and {}",
            summary.written,
            summary.frames,
            job.variants,
            summary.manifest.display()
        );
    } else {
        files::corrupt_file(&job)?;
    }
    Ok(())
}
