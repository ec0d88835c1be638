//! A minimal timing harness (`cargo bench` runs these with `harness = false`): warm-up, then
//! the median and min of repeated runs. Selects backends with `VISTA_BENCH_BACKENDS=flex,ndarray`.
#![allow(dead_code)]

use std::time::Instant;

use burn::tensor::Device;

pub fn backends() -> Vec<(String, Device)> {
    vista::backend::tune_allocator();
    let list = std::env::var("VISTA_BENCH_BACKENDS").unwrap_or_else(|_| "flex,ndarray".into());
    list.split(',')
        .map(|b| {
            let backend: vista::backend::Backend = b.trim().parse().unwrap();
            (b.trim().to_string(), backend.device().unwrap())
        })
        .collect()
}

/// Runs `f` `warmup` times, then `iters` times; prints and returns (median, min) seconds.
pub fn time<F: FnMut()>(label: &str, warmup: usize, iters: usize, mut f: F) -> (f64, f64) {
    for _ in 0..warmup {
        f();
    }
    let mut t: Vec<f64> = (0..iters)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let (med, min) = (t[t.len() / 2], t[0]);
    println!("{label}: median {med:.3} s, min {min:.3} s over {iters} runs");
    (med, min)
}

/// Peak resident set size of this process so far (Linux `VmHWM`), in MB.
pub fn peak_rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
