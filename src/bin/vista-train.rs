//! `vista-train --config configs/<name>.toml`: trains VISTA on CPU or GPU (chosen at run time)
//! and writes atomic, resumable checkpoints whose `model.safetensors` deploys directly.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use vista::backend::Backend;
use vista::data::loader::{test_loaders, Loader};
use vista::data::{DataConfig, SampleIndex, Split};
use vista::train::config::TrainConfig;
use vista::train::trainer::{evaluate, EncoderConfigPolicy, TrainError, Trainer};

#[derive(Parser)]
#[command(about = "Train VISTA (scale-aware visual navigation)")]
struct Args {
    /// Training config (TOML; see configs/README.md).
    #[arg(long)]
    config: PathBuf,
    /// flex (default), ndarray or wgpu; overrides the config.
    #[arg(long)]
    backend: Option<Backend>,
    /// Continue from a checkpoint folder or a run folder (its `latest`).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Data root (its `data_config.toml` is used); overrides data.root and data.config.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Parent folder of the run folder (default: the config's train.out_dir).
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    batch_size: Option<usize>,
    #[arg(long)]
    micro_batch_size: Option<usize>,
    #[arg(long)]
    epochs: Option<u64>,
    #[arg(long)]
    max_steps: Option<u64>,
    /// Encoder weights: a Hugging Face folder or Hub id (e.g. facebook/dinov3-vits16-pretrain-lvd1689m).
    #[arg(long)]
    init_encoder: Option<String>,
    /// With --init-encoder: stop when the folder's config.json differs from the run's
    /// [model.encoder], listing the fields, instead of adopting the folder's config.
    #[arg(long)]
    refuse_encoder_mismatch: bool,
    /// With --resume: accept a config whose training fields (batch size, epochs, seed, data, …)
    /// differ from the checkpoint's. The model can never change.
    #[arg(long)]
    allow_config_change: bool,
}

fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = TrainConfig::from_file(&args.config)?;
    if let Some(b) = args.backend {
        cfg.backend = b;
    }
    if let Some(d) = args.data {
        cfg.data.root = d;
        cfg.data.config = None;
    }
    if let Some(o) = args.out {
        cfg.train.out_dir = o;
    }
    if let Some(b) = args.batch_size {
        cfg.train.batch_size = b;
        if args.micro_batch_size.is_none() && !b.is_multiple_of(cfg.train.micro_batch_size) {
            cfg.train.micro_batch_size = b;
        }
    }
    if let Some(m) = args.micro_batch_size {
        cfg.train.micro_batch_size = m;
    }
    if let Some(e) = args.epochs {
        cfg.train.epochs = e;
    }
    if args.max_steps.is_some() {
        cfg.train.max_steps = args.max_steps;
    }
    if args.init_encoder.is_some() {
        cfg.init_encoder = args.init_encoder;
    }
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.config.display()))?;
    let device = cfg.backend.device().map_err(anyhow::Error::msg)?;

    let root = cfg.data.root.clone();
    let data_path = cfg.data_config_path();
    if !data_path.exists() {
        let Some(preset) = &cfg.data.synth_preset else {
            anyhow::bail!(
                "no data config at {} (set data.config or data.root)",
                data_path.display()
            );
        };
        println!(
            "no data at {}: generating the synthetic world ({preset})",
            root.display()
        );
        let preset = <vista::data::synth::Preset as clap::ValueEnum>::from_str(preset, true)
            .map_err(|e| anyhow::anyhow!("data.synth_preset: {e}"))?;
        let report = vista::data::synth::run(&vista::data::synth::SynthArgs {
            hfov_deg: cfg.data.synth_hfov_deg,
            steer_noise: cfg.data.synth_steer_noise,
            ..vista::data::synth::SynthArgs::new(&root, preset)
        })?;
        println!("{report}");
    }
    // Any root that records its camera, however it was generated.
    vista::data::synth::check_camera(&root, cfg.data.synth_hfov_deg)?;
    vista::data::synth::check_drives(&root, cfg.data.synth_steer_noise)?;
    let data = DataConfig::from_file(&data_path)?;
    let (index, problems) = SampleIndex::build(&root, &data, &cfg.data.sample, Split::Train)?;
    for p in &problems {
        eprintln!("warning: skipped {p}");
    }
    let ad = device.clone().autodiff();
    let loader = Loader::new(index, &data, cfg.data.loader.clone(), cfg.seed, ad)?;
    let tests = if cfg.train.eval {
        let mut lc = cfg.data.loader.clone();
        lc.max_samples_per_epoch = cfg.train.eval_max_samples;
        test_loaders(&root, &data, &cfg.data.sample, lc, cfg.seed, device.clone())?
    } else {
        vec![]
    };

    let run_dir = cfg.run_dir();
    let mut trainer = match &args.resume {
        Some(from) => {
            let (t, notes) =
                Trainer::resume_with(cfg.clone(), from, device.clone(), args.allow_config_change)?;
            for n in notes {
                println!("{n}");
            }
            t
        }
        None => {
            if vista::train::checkpoint::latest(&run_dir).is_some() {
                anyhow::bail!(
                    "{} already holds checkpoints: pass --resume {} to continue, or choose another run_name/--out",
                    run_dir.display(),
                    run_dir.display()
                );
            }
            let model = match cfg.init_encoder.clone() {
                None => Trainer::init_model(&cfg, &device),
                Some(src) => {
                    let policy = if args.refuse_encoder_mismatch {
                        EncoderConfigPolicy::Refuse
                    } else {
                        EncoderConfigPolicy::Adopt
                    };
                    let (model, changed) =
                        Trainer::init_model_from_encoder(&mut cfg, &src, policy, &device)?;
                    for d in &changed {
                        println!("model.encoder adopted from {src}: {d}");
                    }
                    println!("encoder initialized from {src}");
                    model
                }
            };
            Trainer::new(cfg.clone(), model, device.clone())
        }
    };
    if let Some(known) = trainer.known_frames() {
        loader.skip_known_frames(known)?;
    }
    println!(
        "run {} on {:?}: {} training samples/epoch, batch {} (micro {}), {} epochs",
        run_dir.display(),
        cfg.backend,
        loader.epoch_len(),
        cfg.train.batch_size,
        cfg.train.micro_batch_size,
        cfg.train.epochs
    );
    let cfg = trainer.config.clone();
    let mut progress = vista::train::progress::for_stdout(cfg.train.log_every);
    let eval_cfg = cfg.clone();
    let result = trainer.fit(
        &loader,
        |model, state| {
            tests
                .iter()
                .map(|(name, l)| {
                    evaluate(
                        model,
                        &eval_cfg,
                        name,
                        l.batches(0, 0, eval_cfg.train.micro_batch_size),
                        state.step,
                        state.epoch,
                    )
                })
                .collect()
        },
        &mut *progress,
    );
    if let Some((s, bytes)) = trainer.feature_stats() {
        println!(
            "feature cache: {} frames encoded, {} answered from the cache, {} MiB held{}",
            s.encoded,
            s.hits,
            bytes >> 20,
            if s.not_kept > 0 {
                format!(
                    " ({} encoded again: train.feature_cache_bytes is full)",
                    s.not_kept
                )
            } else {
                String::new()
            }
        );
    }
    vista::train::plot::loss_curve(&run_dir)?;
    match result {
        Ok(()) => {
            let latest = vista::train::checkpoint::latest(&run_dir).expect("a checkpoint");
            println!("done: {}", latest.join("model.safetensors").display());
            Ok(())
        }
        Err(e @ TrainError::NonFinite { .. }) => Err(e.into()),
        Err(TrainError::Other(e)) => Err(e),
    }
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
