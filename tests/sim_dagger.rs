//! `vista-sim dagger`: the committed VISTA drives a training world, and the expert's ways back
//! from the poses it reached come out as a dataset the project's own loader reads, each drive
//! continuous from the model's last poses into the expert's, clear of the walls, and back on
//! the recorded route at its end.

use burn::tensor::Device;
use vista::data::config::{DataConfig, SampleConfig};
use vista::data::sample::SampleIndex;
use vista::data::split::Split;
use vista::data::synth::{route_worlds, Preset, SynthArgs};
use vista::data::trajectory::Trajectory;
use vista::eval::closed_loop::dagger::{collect, DaggerConfig};
use vista::eval::closed_loop::{Cell, TrialOptions};
use vista::geometry::distance;
use vista::sim::{Scenario, ScenarioConfig, ScenarioKind};

#[test]
fn dagger_drives_are_a_dataset_that_returns_to_the_route() {
    let root = tempfile::tempdir().unwrap();
    let seed = SynthArgs::new(root.path(), Preset::Sim).seed;
    let worlds: Vec<(ScenarioKind, u64)> = route_worlds(Preset::Sim, seed)
        .into_iter()
        .take(1)
        .collect();
    assert_eq!(worlds[0].0, ScenarioKind::SharpTurn);
    assert!(worlds[0].1 >= 1_000_000, "a training seed: {worlds:?}");
    let cfg = DaggerConfig {
        starts_per_world: 3,
        tail_ticks: None,
        prefix: 8,
        frames: 60,
        drive: ScenarioConfig::default().drive,
        jpeg_quality: 90,
        seed: 0,
    };
    let checkpoint = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("checkpoints/sim/sim_vista.safetensors");
    let cell = Cell::new("A", 0.4, 4.0);
    let run = |name: &str| {
        collect(
            &checkpoint,
            &worlds,
            &cell,
            &TrialOptions::default(),
            &cfg,
            root.path(),
            name,
            &Device::flex(),
            &|l| eprintln!("{l}"),
        )
    };
    let report = run("sim_dagger").unwrap();
    eprintln!("{report:?}");
    assert_eq!(report.worlds, 1);
    assert_eq!(report.trajectories + report.skipped, 3, "{report:?}");
    assert!(report.trajectories >= 2, "{report:?}");

    let scenario = Scenario::new(worlds[0].0, worlds[0].1).unwrap();
    let mut frames = 0;
    let mut moving_on = 0;
    for t in 0..report.trajectories {
        let traj = Trajectory::load(&root.path().join(format!("sim_dagger/traj_{t:04}"))).unwrap();
        frames += traj.len();
        assert!(traj.len() > cfg.prefix + 10 && traj.len() <= cfg.prefix + cfg.frames);
        for w in traj.positions.windows(2) {
            let step = distance(w[0], w[1]);
            // At most v_max / f_ctrl = 0.1 m per frame: the model's prefix runs on into the
            // expert without a jump.
            assert!(step < 0.11, "traj {t}: step of {step:.3} m");
        }
        // The expert goes on at the model's speed instead of starting from rest.
        let step = |i: usize| distance(traj.positions[i], traj.positions[i + 1]);
        if step(cfg.prefix) > 0.6 * step(cfg.prefix - 1) {
            moving_on += 1;
        }
        for p in &traj.positions[cfg.prefix..] {
            assert!(
                scenario.world.clearance(p[0], p[1], 1.0) >= 0.2,
                "traj {t}: {p:?}"
            );
        }
        let end = traj.positions.last().unwrap();
        let off = scenario
            .recording
            .iter()
            .map(|q| distance([q.x, q.y], *end))
            .fold(f64::INFINITY, f64::min);
        assert!(off < 0.1, "traj {t} ends {off:.2} m off the route");
    }
    assert_eq!(frames, report.frames);
    assert!(
        moving_on >= report.trajectories / 2,
        "{moving_on} of {report:?}"
    );

    let data = DataConfig::from_file(&root.path().join("data_config.toml")).unwrap();
    let ds = data.dataset("sim_dagger").unwrap();
    assert_eq!(ds.processed_rate_hz, 4.0);
    let (index, problems) =
        SampleIndex::build(root.path(), &data, &SampleConfig::default(), Split::Train).unwrap();
    assert!(problems.is_empty(), "{problems:?}");
    assert!(!index.is_empty());

    // The same name again is refused by name, not overwritten.
    let err = format!("{:#}", run("sim_dagger").unwrap_err());
    assert!(err.contains("sim_dagger"), "{err}");
}
