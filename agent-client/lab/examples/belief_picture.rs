//! The picture of RESULTS.md: for one clustered run, the true survivor density, the learned
//! prior the team holds after 2 h, and its posterior heatmap after 2 h, side by side (true
//! survivors marked). Evaluation code: it reads the world's truth to draw it, the team never
//! does.
//!
//! `cargo run --release -p xface-lab --example belief_picture -- scenarios/robust/R7-rubble-D.toml 7 results`

use std::path::PathBuf;

use anyhow::{Context, Result};
use xface_lab::plot::{HeatPanel, heatmap_panels};
use xface_scenarios::episode::play;
use xface_scenarios::policy::Greedy;
use xface_scenarios::truth::WorldFile;
use xface_scenarios::world::World;

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let path = PathBuf::from(
        args.next()
            .unwrap_or_else(|| "scenarios/robust/R7-rubble-D.toml".into()),
    );
    let run: u64 = args.next().map_or(Ok(7), |s| s.parse()).context("seed")?;
    let out = PathBuf::from(args.next().unwrap_or_else(|| "results".into()));
    let file = WorldFile::load(&path)?;
    let seed = xface_lab::eval::run_seed(run, 0);
    let (scenario, truth) = file.resolve_seeded(seed);
    let mut world = World::with_truth(scenario, truth, seed)?;
    let mut policy = Greedy::adaptive(xface_agent::shipped_prior::shipped()?, Default::default());
    let two_hours = world.scenario().hours_to_ticks(2.0);
    let team = play(&mut world, seed, &mut policy, two_hours);
    let dims = world.map().dims;
    let (w, h) = (usize::from(dims.width), usize::from(dims.height));
    let survivors: Vec<(usize, usize)> = (0..dims.cells())
        .filter(|&i| world.truth().has_survivor(i))
        .map(|i| {
            let c = dims.cell(i);
            (usize::from(c.x), usize::from(c.y))
        })
        .collect();
    let belief = team.belief().context("adaptive has a belief")?;
    let blocked = &world.map().obstacles;
    let found = team.picture.confirmed_count();
    let panels = [
        HeatPanel {
            title: "true survivor density".into(),
            width: w,
            height: h,
            values: world.truth().density(),
            blocked,
            marks: &survivors,
        },
        HeatPanel {
            title: "learned prior after 2 h".into(),
            width: w,
            height: h,
            values: belief.prior(),
            blocked,
            marks: &[],
        },
        HeatPanel {
            title: format!("posterior after 2 h ({found} confirmed)"),
            width: w,
            height: h,
            values: &team.picture.heat,
            blocked,
            marks: &survivors,
        },
    ];
    let title = format!(
        "{}: truth, learned prior and posterior (adaptive, seed {run})",
        world.scenario().name
    );
    let png = heatmap_panels(&title, "belief_picture", &panels, &out)?;
    let est = belief.estimate();
    println!(
        "{}: {found}/{} confirmed after 2 h; estimated fa {:.4}, pd {:.3}; prior weights {:?}",
        png.display(),
        world.survivors_total(),
        est.fa,
        est.pd[0],
        belief.prior_model().0.weights
    );
    Ok(())
}
