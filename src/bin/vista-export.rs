//! `vista-export`: a training checkpoint → a deployment safetensors file (f32 or f16) that
//! rebuilds the model alone (its config is in the metadata) and loads in Python with
//! `safetensors.torch.load_file`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use vista::model::weights::{read_safetensors, write_safetensors, Precision};
use vista::train::checkpoint;

#[derive(Parser)]
#[command(about = "Export a VISTA checkpoint for deployment")]
struct Args {
    /// A checkpoint folder (`step-*`), a run folder (uses its `latest`), or a model.safetensors.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Output file.
    #[arg(long)]
    out: PathBuf,
    /// Store weights as f16 (half the size; loads back as f32).
    #[arg(long)]
    f16: bool,
}

fn run(args: Args) -> anyhow::Result<()> {
    let file = if args.checkpoint.is_file() {
        args.checkpoint.clone()
    } else if args.checkpoint.join(checkpoint::MODEL_FILE).is_file() {
        args.checkpoint.join(checkpoint::MODEL_FILE)
    } else {
        checkpoint::latest(&args.checkpoint)
            .map(|d| d.join(checkpoint::MODEL_FILE))
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "{}: not a checkpoint, a run folder with `latest`, or a safetensors file",
                    args.checkpoint.display()
                )
            })?
    };
    let (tensors, mut meta) = read_safetensors(&file)?;
    if !meta.contains_key(vista::model::vista::META_MODEL_CONFIG) {
        anyhow::bail!(
            "{}: no `{}` metadata — not a VISTA checkpoint",
            file.display(),
            vista::model::vista::META_MODEL_CONFIG
        );
    }
    let precision = if args.f16 {
        Precision::F16
    } else {
        Precision::F32
    };
    meta.insert(
        "vista.precision".into(),
        if args.f16 { "f16" } else { "f32" }.into(),
    );
    write_safetensors(&args.out, &tensors, &meta, precision)?;
    println!(
        "{} tensors from {} → {} ({})",
        tensors.len(),
        file.display(),
        args.out.display(),
        if args.f16 { "f16" } else { "f32" }
    );
    Ok(())
}

fn main() -> ExitCode {
    vista::backend::tune_allocator();
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
