//! `vsgrasp merge`: the parts of a sharded `experiment2` or `sweep` (`--shard K/N`) combined
//! into the report one unsharded run writes; one whole report alone is rewritten as it is, its
//! tables and figures re-rendered.

use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// The parts' output folders (or their `table1.json` / `sweep.json`), one per part; or one
    /// whole run's, to re-render its tables and figures.
    #[arg(required = true)]
    pub parts: Vec<PathBuf>,
    /// Where to write the whole report.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: &MergeArgs) -> Result<(), String> {
    let files: Vec<PathBuf> = args
        .parts
        .iter()
        .map(|p| {
            if p.is_dir() {
                ["table1.json", "sweep.json"]
                    .iter()
                    .map(|f| p.join(f))
                    .find(|f| f.exists())
                    .ok_or_else(|| format!("{} holds no table1.json or sweep.json", p.display()))
            } else {
                Ok(p.clone())
            }
        })
        .collect::<Result<_, _>>()?;
    let name = |f: &PathBuf| f.file_name().map(|n| n.to_string_lossy().into_owned());
    let kind = name(&files[0]);
    if files.iter().any(|f| name(f) != kind) {
        return Err(
            "the parts must all be table1.json (experiment2) or all sweep.json (sweep)".into(),
        );
    }
    let md = match kind.as_deref() {
        Some("table1.json") => super::experiment2::merge(&files, &args.out)?,
        Some("sweep.json") => super::sweep::merge(&files, &args.out)?,
        _ => {
            return Err(format!(
                "{}: give the parts' table1.json or sweep.json (or their folders)",
                files[0].display()
            ))
        }
    };
    println!("{md}");
    Ok(())
}
