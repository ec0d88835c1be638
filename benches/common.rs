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

/// The PyTorch reference's timings (`tools/vista_reference.py bench`), when a Python with torch
/// is named in `VISTA_TORCH_PY`; None (with the reason printed) otherwise.
pub fn torch_reference() -> Option<serde_json::Value> {
    let py = std::env::var("VISTA_TORCH_PY").ok()?;
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/vista_reference.py");
    let iters = std::env::var("VISTA_BENCH_ITERS").unwrap_or_else(|_| "5".into());
    let out = match std::process::Command::new(&py)
        .args([script, "bench", &iters])
        .output()
    {
        Ok(o) if o.status.success() => o,
        Ok(o) => {
            println!(
                "PyTorch reference failed ({}): {}",
                o.status,
                String::from_utf8_lossy(&o.stderr)
                    .lines()
                    .last()
                    .unwrap_or("")
            );
            return None;
        }
        Err(e) => {
            println!("PyTorch reference: cannot run {py}: {e}");
            return None;
        }
    };
    let text = String::from_utf8_lossy(&out.stdout);
    match text
        .lines()
        .last()
        .map(serde_json::from_str::<serde_json::Value>)
    {
        Some(Ok(v)) => Some(v),
        _ => {
            println!("PyTorch reference: no JSON line in its output");
            None
        }
    }
}

/// "x.xx×" of ours against the reference, or n/a.
pub fn ratio(ours: f64, reference: Option<f64>) -> String {
    match reference {
        Some(r) if r > 0.0 => format!("{:.2}×", ours / r),
        _ => "n/a".into(),
    }
}
