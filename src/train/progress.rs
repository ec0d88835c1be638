//! Progress display: an indicatif bar on a terminal, plain lines otherwise (logs, CI).

use std::io::IsTerminal;

use indicatif::{ProgressBar, ProgressStyle};

use super::trainer::{EvalMetrics, Progress, StepMetrics};

/// Picks the bar when stdout is a terminal.
pub fn for_stdout(log_every: u64) -> Box<dyn Progress> {
    if std::io::stdout().is_terminal() {
        Box::new(Bar { bar: None })
    } else {
        Box::new(Lines {
            every: log_every.max(1),
            total: 0,
        })
    }
}

struct Bar {
    bar: Option<ProgressBar>,
}

impl Progress for Bar {
    fn start(&mut self, total: u64, done: u64) {
        let bar = ProgressBar::new(total).with_position(done);
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} epoch {prefix} [{bar:30}] {pos}/{len} steps  {msg}  ETA {eta}",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        self.bar = Some(bar);
    }
    fn step(&mut self, m: &StepMetrics) {
        if let Some(b) = &self.bar {
            b.set_prefix(m.epoch.to_string());
            b.set_message(format!(
                "loss {:.4} (act {} dist {:.3})  lr {:.2e}  {:.1} samples/s",
                m.loss,
                opt(m.action_loss, 4),
                m.distance_loss,
                m.lr,
                m.samples_per_s
            ));
            b.set_position(m.step);
        }
    }
    fn eval(&mut self, m: &EvalMetrics) {
        self.message(&eval_line(m));
    }
    fn message(&mut self, text: &str) {
        match &self.bar {
            Some(b) => b.println(text),
            None => println!("{text}"),
        }
    }
    fn finish(&mut self) {
        if let Some(b) = self.bar.take() {
            b.finish();
        }
    }
}

struct Lines {
    every: u64,
    total: u64,
}

impl Progress for Lines {
    fn start(&mut self, total: u64, done: u64) {
        self.total = total;
        println!("training: {total} steps ({done} done)");
    }
    fn step(&mut self, m: &StepMetrics) {
        if m.step.is_multiple_of(self.every) || m.step == self.total {
            println!(
                "step {}/{} epoch {} loss {:.5} action {} distance {:.4} cos {} lr {:.3e} enc_lr {:.3e} grad_norm {:.3} {:.1} samples/s",
                m.step, self.total, m.epoch, m.loss, opt(m.action_loss, 5), m.distance_loss,
                opt(m.cos_sim, 3), m.lr, m.encoder_lr, m.grad_norm, m.samples_per_s
            );
        }
    }
    fn eval(&mut self, m: &EvalMetrics) {
        println!("{}", eval_line(m));
    }
    fn message(&mut self, text: &str) {
        println!("{text}");
    }
    fn finish(&mut self) {}
}

fn eval_line(m: &EvalMetrics) -> String {
    format!(
        "eval epoch {} {}: {} samples, loss {:.5} action {} (over {} labelled) distance {:.4} cos {}",
        m.epoch,
        m.dataset,
        m.samples,
        m.loss,
        opt(m.action_loss, 5),
        m.action_samples,
        m.distance_loss,
        opt(m.cos_sim, 3)
    )
}

/// A metric that may be undefined (no labelled sample): "n/a (all masked)", never a 0.
fn opt(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(v) => format!("{v:.digits$}"),
        None => "n/a (all masked)".into(),
    }
}
