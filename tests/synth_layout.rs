//! `run` writes the GNM layout: numbered JPEGs matching the renderer, numpy pickles of the
//! driven poses, seeded disjoint splits and a data config with only the loader's keys.

use std::collections::BTreeSet;
use std::fs;

use vista::data::synth::npy_pickle::traj_data_pickle;
use vista::data::synth::{preset_specs, run, Preset, SynthArgs};
use vista::rng::SplitMix64;
use vista::sim::{drive, render, Planner, World};

fn lines(p: &std::path::Path) -> Vec<String> {
    fs::read_to_string(p)
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect()
}

#[test]
fn tiny_preset_layout_and_contents() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("synth");
    let mut args = SynthArgs::new(&root, Preset::Tiny);
    args.seed = 4;
    let report = run(&args).unwrap();
    let (specs, cam) = preset_specs(Preset::Tiny);
    assert_eq!(report.datasets.len(), 3);
    assert_eq!(report.frames, 3 * 3 * 48);

    let config: toml::Value =
        toml::from_str(&fs::read_to_string(root.join("data_config.toml")).unwrap()).unwrap();
    let mut steps = vec![];
    for (spec, rep) in specs.iter().zip(&report.datasets) {
        let c = &config["datasets"][&spec.name];
        let keys: BTreeSet<&str> = c.as_table().unwrap().keys().map(|k| k.as_str()).collect();
        let want: BTreeSet<&str> = [
            "data_folder",
            "split_folder",
            "processed_rate_hz",
            "min_rate_hz",
            "metric_waypoint_spacing",
            "end_slack",
            "image_kind",
        ]
        .into();
        assert_eq!(keys, want);
        assert_eq!(c["data_folder"].as_str().unwrap(), spec.name);
        assert_eq!(
            c["processed_rate_hz"].as_float().unwrap(),
            spec.drive.rate_hz
        );
        steps.push(c["metric_waypoint_spacing"].as_float().unwrap());
        assert!((steps.last().unwrap() - rep.mean_step_m).abs() < 1e-3);

        let train = lines(&root.join(format!("data_splits/{}/train/traj_names.txt", spec.name)));
        let test = lines(&root.join(format!("data_splits/{}/test/traj_names.txt", spec.name)));
        assert_eq!((train.len(), test.len()), (2, 1));
        let all: BTreeSet<&String> = train.iter().chain(&test).collect();
        assert_eq!(all.len(), 3);

        let world = World::generate(&spec.world, spec.world_seed(4)).unwrap();
        let planner = Planner::new(&world, spec.drive.radius + spec.drive.margin).unwrap();
        for t in 0..3 {
            let name = format!("traj_{t:04}");
            assert!(all.contains(&name));
            let tdir = root.join(&spec.name).join(&name);
            let jpgs = fs::read_dir(&tdir)
                .unwrap()
                .filter(|e| e.as_ref().unwrap().path().extension().unwrap() == "jpg")
                .count();
            assert_eq!(jpgs, 48);
            // The pickle holds exactly the poses the robot drove.
            let mut rng = SplitMix64::derive(spec.world_seed(4), &[t as u64]);
            let poses = drive::drive(&planner, &spec.drive, &mut rng).unwrap();
            let pos: Vec<[f64; 2]> = poses.iter().map(|p| [p.x, p.y]).collect();
            let yaw: Vec<f64> = poses.iter().map(|p| p.yaw).collect();
            assert_eq!(
                fs::read(tdir.join("traj_data.pkl")).unwrap(),
                traj_data_pickle(&pos, &yaw).unwrap()
            );
            // And frame i is the view from pose i (up to JPEG loss).
            for i in [0usize, 47] {
                let img = image::open(tdir.join(format!("{i}.jpg")))
                    .unwrap()
                    .to_rgb8();
                let want = render(&world, poses[i], &cam);
                assert_eq!(img.dimensions(), want.dimensions());
                let err: f64 = img
                    .as_raw()
                    .iter()
                    .zip(want.as_raw())
                    .map(|(&a, &b)| (a as f64 - b as f64).abs())
                    .sum::<f64>()
                    / img.as_raw().len() as f64;
                assert!(err < 8.0, "{}/{name}/{i}.jpg differs by {err}", spec.name);
            }
        }
    }
    // Step sizes differ like GoStanford < SACSoN < TartanDrive.
    assert!(
        steps[0] < steps[1] && steps[1] < steps[2],
        "steps {steps:?}"
    );

    // Same seed, same bytes; existing data is not overwritten by accident.
    assert!(run(&args).is_err());
    let again = dir.path().join("again");
    let mut args2 = args.clone();
    args2.out = again.clone();
    run(&args2).unwrap();
    for f in [
        "synth_mid/traj_0001/traj_data.pkl",
        "synth_fast/traj_0002/17.jpg",
        "data_config.toml",
    ] {
        assert_eq!(
            fs::read(root.join(f)).unwrap(),
            fs::read(again.join(f)).unwrap(),
            "{f}"
        );
    }
    args2.overwrite = true;
    args2.trajectories = Some(2);
    let r = run(&args2).unwrap();
    assert_eq!(r.frames, 3 * 2 * 48);
    assert!(!again.join("synth_slow/traj_0002").exists());
}

#[test]
fn bad_arguments_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = SynthArgs::new(dir.path(), Preset::Tiny);
    a.frames = Some(1);
    assert!(run(&a).unwrap_err().to_string().contains("--frames"));
    let mut a = SynthArgs::new(dir.path(), Preset::Tiny);
    a.width = Some(2);
    assert!(run(&a).unwrap_err().to_string().contains("camera"));
    let mut a = SynthArgs::new(dir.path(), Preset::Tiny);
    a.jpeg_quality = 0;
    assert!(run(&a).is_err());
}

/// A sim preset cut to seconds: `trajectories` per dataset over `worlds` worlds, 40 frames
/// of 32 × 24.
fn small_sim(
    root: &std::path::Path,
    preset: Preset,
    trajectories: usize,
    worlds: usize,
) -> SynthArgs {
    let mut args = SynthArgs::new(root, preset);
    args.trajectories = Some(trajectories);
    args.worlds = Some(worlds);
    args.frames = Some(40);
    args.width = Some(32);
    args.height = Some(24);
    args
}

/// The `sim` preset: trajectory t drives world t mod n; route worlds are the benchmark's
/// scenario kinds under training seeds (never an evaluation seed), driven along their route.
#[test]
fn sim_preset_drives_many_worlds_and_scenario_routes() {
    use vista::data::synth::{Worlds, TRAIN_WORLD_SEED_BASE};
    use vista::sim::{Scenario, ScenarioConfig};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("sim");
    let report = run(&small_sim(&root, Preset::Sim, 4, 3)).unwrap();
    assert_eq!(report.datasets.len(), 4);
    let (specs, _) = preset_specs(Preset::Sim);
    let slow = &specs[0];
    assert_eq!(slow.worlds, Worlds::Routes(50));
    let seeds: Vec<u64> = (0..3).map(|w| slow.world_seed_of(0, w)).collect();
    assert!(
        seeds.iter().all(|&s| s >= TRAIN_WORLD_SEED_BASE),
        "{seeds:?}"
    );
    assert_eq!(seeds.iter().collect::<BTreeSet<_>>().len(), 3);
    // traj_0000 drives route world 0 (a sharp turn) from its start, after standing still
    // there for 1–4 s (8–32 frames at 8 Hz): a deployed robot starts from rest. (traj_0003,
    // past the 3 worlds' recordings, is world 0's recovery drive: `drive_recovery`'s tests.)
    assert_eq!(slow.start_wait_s, (1.0, 4.0));
    let cfg = ScenarioConfig {
        drive: slow.drive.clone(),
        loop_laps: 1,
        ..ScenarioConfig::default()
    };
    let sc = Scenario::with_config(slow.route_kind(0), seeds[0], &cfg).unwrap();
    for t in ["traj_0000"] {
        let traj =
            vista::data::trajectory::Trajectory::load(&root.join("sim_slow").join(t)).unwrap();
        assert_eq!(traj.len(), 40, "{t}: the route is cut at --frames");
        let start = sc.recording[0];
        let wait = traj
            .positions
            .iter()
            .zip(&traj.yaws)
            .take_while(|(p, &yaw)| p[0] == start.x && p[1] == start.y && yaw == start.yaw)
            .count()
            - 1;
        assert!((8..=32).contains(&wait), "{t}: waits {wait} frames");
        let driven = &traj.positions[wait..];
        for (p, q) in driven.iter().zip(&sc.recording) {
            assert!(
                (p[0] - q.x).abs() < 1e-9 && (p[1] - q.y).abs() < 1e-9,
                "{t}"
            );
        }
        assert_ne!(
            sc.recording[1], start,
            "the recording itself starts moving at once"
        );
    }
    // Generated buildings: world 0 keeps the one-world seed, the others get their own.
    let wander = &specs[3];
    assert_eq!(wander.world_seed_of(0, 0), wander.world_seed(0));
    let ws: BTreeSet<u64> = (0..3).map(|w| wander.world_seed_of(0, w)).collect();
    assert_eq!(ws.len(), 3);
    assert_eq!(report.datasets[3].trajectories, 4);
}

/// The `sim-rooms` preset: `sim`'s datasets unchanged, plus `sim_rooms`, whose every world is
/// a `rooms` scenario under a training seed of its own, driven along that scenario's route.
#[test]
fn sim_rooms_preset_adds_rooms_routes_only() {
    use vista::data::synth::{route_worlds, Worlds, TRAIN_WORLD_SEED_BASE};
    use vista::sim::{Scenario, ScenarioConfig, ScenarioKind};
    let (sim, _) = preset_specs(Preset::Sim);
    let (rooms, _) = preset_specs(Preset::SimRooms);
    assert_eq!(rooms.len(), sim.len() + 1);
    for (a, b) in sim.iter().zip(&rooms) {
        assert_eq!((&a.name, a.worlds), (&b.name, b.worlds));
    }
    let extra = &rooms[sim.len()];
    assert_eq!(extra.name, "sim_rooms");
    assert_eq!(extra.worlds, Worlds::RoutesOf(ScenarioKind::Rooms, 100));
    assert!((0..100).all(|w| extra.route_kind(w) == ScenarioKind::Rooms));
    // Its worlds are new training worlds: no evaluation seed, none of `sim`'s.
    let old: BTreeSet<u64> = route_worlds(Preset::Sim, 0).iter().map(|w| w.1).collect();
    let all = route_worlds(Preset::SimRooms, 0);
    let new: Vec<_> = all.iter().filter(|w| !old.contains(&w.1)).collect();
    assert_eq!(new.len(), 100);
    assert!(new
        .iter()
        .all(|&&(k, s)| k == ScenarioKind::Rooms && s >= TRAIN_WORLD_SEED_BASE));
    assert_eq!(
        all.iter().map(|w| w.1).collect::<BTreeSet<_>>().len(),
        all.len()
    );

    // Generated small: sim_rooms' first trajectory drives its world 0's rooms route.
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("simrooms");
    let report = run(&small_sim(&root, Preset::SimRooms, 1, 1)).unwrap();
    assert_eq!(report.datasets.len(), 5);
    let cfg = ScenarioConfig {
        drive: extra.drive.clone(),
        loop_laps: 1,
        ..ScenarioConfig::default()
    };
    let sc = Scenario::with_config(ScenarioKind::Rooms, extra.world_seed_of(0, 0), &cfg).unwrap();
    let traj =
        vista::data::trajectory::Trajectory::load(&root.join("sim_rooms/traj_0000")).unwrap();
    let start = sc.recording[0];
    assert_eq!(
        (traj.positions[0][0], traj.positions[0][1]),
        (start.x, start.y)
    );
    let last = traj.positions.last().unwrap();
    assert!(
        sc.recording
            .iter()
            .any(|q| (last[0] - q.x).abs() < 1e-9 && (last[1] - q.y).abs() < 1e-9),
        "the drive leaves the rooms route"
    );
}
