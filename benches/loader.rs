//! Loader throughput: samples/s for k = 5 at 192×192 from 160×120 JPEGs (the demo camera),
//! with flip only and with every augmentation, each with the frame cache off (every frame
//! decoded: a dataset much larger than the cache) and at its default bound. Prints where the
//! CPU time goes (decode, crop+resize, copy+augment+normalize, tensor build), summed over
//! workers. `VISTA_LOADER_WORKERS` (default 0 = all cores) and `VISTA_LOADER_SAMPLES`
//! (default 960) adjust the run.

mod common;

use std::time::Instant;

use burn::tensor::Device;
use vista::data::augment::AugmentConfig;
use vista::data::loader::{Loader, LoaderConfig};
use vista::data::synth::{run, Preset, SynthArgs};
use vista::data::{DataConfig, SampleConfig, SampleIndex, Split};

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// User + system CPU seconds of this process so far (Linux `/proc/self/stat`, clock ticks of
/// 1/100 s): throughput per CPU-second does not depend on what else loads the machine.
fn cpu_seconds() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = s.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<f64> = after
        .split_whitespace()
        .filter_map(|v| v.parse().ok())
        .collect();
    // After the command name: state (not numeric, dropped), ppid, …; utime and stime are
    // fields 14 and 15 of the line, indices 10 and 11 here.
    f.get(10).copied().unwrap_or(0.0) / 100.0 + f.get(11).copied().unwrap_or(0.0) / 100.0
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let mut args = SynthArgs::new(dir.path(), Preset::Demo);
    args.trajectories = Some(4);
    let report = run(&args).unwrap();
    println!("{report}");
    let data = DataConfig::from_file(&dir.path().join("data_config.toml")).unwrap();
    let (index, _) =
        SampleIndex::build(dir.path(), &data, &SampleConfig::default(), Split::All).unwrap();
    let workers = env("VISTA_LOADER_WORKERS", 0);
    let samples = env("VISTA_LOADER_SAMPLES", 960).min(index.len());
    let batch = 32;
    println!(
        "{} anchors; {samples} samples per run in batches of {batch}, k = {}, 192×192, \
         workers = {workers} ({} threads)",
        index.len(),
        index.config().context,
        if workers == 0 {
            rayon::current_num_threads()
        } else {
            workers
        }
    );
    let cases = [
        ("flip only", AugmentConfig::default()),
        ("all augmentations", AugmentConfig::all()),
    ];
    for (name, augment) in cases {
        for (cache_name, cache_bytes) in [("no cache", 0usize), ("512 MiB cache", 512 << 20)] {
            let cfg = LoaderConfig {
                workers,
                cache_bytes,
                max_samples_per_epoch: Some(samples),
                augment: augment.clone(),
                ..LoaderConfig::default()
            };
            let loader = Loader::new(index.clone(), &data, cfg, 0, Device::flex()).unwrap();
            let (t, cpu0) = (Instant::now(), cpu_seconds());
            let mut n = 0;
            for b in loader.batches(0, 0, batch) {
                n += b.unwrap().len();
            }
            let secs = t.elapsed().as_secs_f64();
            let cpu = cpu_seconds() - cpu0;
            let s = loader.stats();
            let per = |x: f64| 1e3 * x / n as f64;
            println!(
                "{name:<18} {cache_name:<14}: {:>6.0} samples/s ({n} in {secs:.2} s), {:.0} per CPU-s \
                 | CPU ms/sample: \
                 decode {:.2}, crop+resize {:.2}, copy+augment+normalize {:.2}, tensors {:.2} | \
                 cache hits {} misses {}",
                n as f64 / secs,
                n as f64 / cpu,
                per(s.decode_s),
                per(s.resize_s),
                per(s.augment_s),
                per(s.tensor_s),
                s.cache.hits,
                s.cache.misses,
            );
        }
    }
    if let Some(mb) = common::peak_rss_mb() {
        println!("peak RSS {mb:.0} MB");
    }
}
