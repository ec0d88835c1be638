//! Generates the synthetic datasets: `cargo run --release --example synth -- --out data/synth`
//! (the same arguments as `vista-data synth`).

use clap::Parser;
use vista::data::synth::{run, SynthArgs};

#[derive(Parser)]
#[command(about = "Write the synthetic VISTA datasets in the GNM layout")]
struct Cli {
    #[command(flatten)]
    args: SynthArgs,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let report = run(&cli.args)?;
    print!("{report}");
    Ok(())
}
