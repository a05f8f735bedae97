//! Contract (issues: never at fault; every claim checked by a test that can fail): in the
//! default campaign's random everyday worlds (boxes, walls, low obstacles, pedestrians
//! crossing, link faults, planner crashes) no robot causes a collision, and the goals the
//! drawn worlds leave a way to are reached. Sized by `CBF_CAMPAIGN_TRIALS` (default 64).

use onboard::link::FaultKind;
use sim_bridge::batch::{randomize_with, run_batch, BatchPlan};
use sim_bridge::campaign::Campaign;
use sim_bridge::world::ShapeKind;
use sim_bridge::Scenario;

/// Not the seed the CI's short campaign or the README's campaign draw: other worlds.
const SEED: u64 = 9100;

/// Obstacles at most this tall are low: under a humanoid's lidar, seen only by its
/// downward beams or remembered by the local map, metres.
const LOW_M: f64 = 0.5;

/// What the drawn trials hold, so the test fails if the campaign stops drawing the
/// worlds it claims to.
#[derive(Debug, Default)]
struct Drawn {
    walkers: usize,
    crashes: usize,
    faults: usize,
    walls: usize,
    low: usize,
    cars: usize,
}

fn what_is_drawn(scenarios: &[(String, Scenario)], campaign: &Campaign, trials: usize) -> Drawn {
    let mut drawn = Drawn::default();
    for k in 0..trials {
        let (_, base) = &scenarios[k % scenarios.len()];
        let Some((s, faults)) = randomize_with(base, SEED + k as u64, &campaign.randomize) else {
            continue;
        };
        let obstacles = &s.world.obstacles;
        drawn.walkers += usize::from(obstacles.len() > base.world.obstacles.len());
        drawn.faults += usize::from(!faults.is_empty());
        drawn.crashes += usize::from(faults.iter().any(|f| f.kind == FaultKind::PlannerCrash));
        drawn.walls +=
            usize::from(obstacles.iter().any(|o| {
                o.shape == ShapeKind::Box && o.size.is_some_and(|[l, w]| l.max(w) >= 2.0)
            }));
        drawn.low += usize::from(obstacles.iter().any(|o| o.height <= LOW_M));
        drawn.cars += usize::from(
            s.robots
                .iter()
                .any(|r| r.dynamics != sim_bridge::scenario::DynamicsKind::SingleIntegrator),
        );
    }
    drawn
}

#[test]
fn random_everyday_worlds_are_never_at_fault() {
    let trials: usize = std::env::var("CBF_CAMPAIGN_TRIALS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64);
    let path = tests::repo_root().join("campaigns/default.toml");
    let campaign = Campaign::from_file(&path).unwrap();
    let scenarios: Vec<(String, Scenario)> = campaign
        .scenario_files(&path)
        .unwrap()
        .into_iter()
        .map(|f| {
            let s = Scenario::from_file(&f).unwrap();
            (f.display().to_string(), s)
        })
        .collect();
    let drawn = what_is_drawn(&scenarios, &campaign, trials);
    println!("drawn over {trials} trials: {drawn:?}");
    for (what, n) in [
        ("pedestrians", drawn.walkers),
        ("link faults", drawn.faults),
        ("planner crashes", drawn.crashes),
        ("walls", drawn.walls),
        ("low obstacles", drawn.low),
        ("cars", drawn.cars),
    ] {
        assert!(n > 0, "no trial of {trials} draws {what}: {drawn:?}");
    }
    let plan = BatchPlan {
        randomize: campaign.randomize.clone(),
        campaign: Some(path.display().to_string()),
    };
    let report = run_batch(&scenarios, trials, SEED, 4, &plan, &|| {});
    println!("{}", report.human());
    assert_eq!(report.trials, trials);
    assert_eq!(report.errors, 0, "{:#?}", report.failed_trials);
    assert_eq!(
        report.collisions_at_fault,
        0,
        "trials at fault: {:#?}",
        report
            .failed_trials
            .iter()
            .filter(|t| t.cause == "collision at fault")
            .collect::<Vec<_>>()
    );
    // A filter that only brakes is never at fault and reaches nothing.
    assert!(
        report.goal_reached * 100 >= report.goal_expected * 85,
        "{} of {} reachable goals reached",
        report.goal_reached,
        report.goal_expected
    );
}
