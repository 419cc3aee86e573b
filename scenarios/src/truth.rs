//! What the world really is: the `[truth]` table of a scenario file, parsed here and only
//! here (docs/file-formats.md, `[truth]`).
//!
//! `xface-protocol` accepts `[truth]` and drops it unread, so the core and everything that
//! decides from a [`Scenario`] cannot see it. This module reads the table again from the
//! file's text into a [`TruthFile`], draws its ranges with their own seed stream
//! ([`Stream::TruthDraw`], so the nominal draw of a training file is unchanged), and places
//! survivors ([`Placement`]). The world senses with it; the evaluation-only `greedy-truth`
//! plans on it through [`crate::knowledge`]; nothing else receives it.

use std::path::Path;

use rand::seq::index;
use rand::{Rng, RngExt};
use serde::Deserialize;
use xface_protocol::picture::grid::Dims;
use xface_protocol::picture::map::Map;
use xface_protocol::scenario::{AgentKind, Param, Scenario, ScenarioError, ScenarioFile};
use xface_protocol::seed::{self, Stream};

/// A scenario file with its truth: what `xface-eval`, training and the simulated sensor load.
#[derive(Clone, Debug, PartialEq)]
pub struct WorldFile {
    /// The team's view (the nominal model), as the core reads it.
    pub scenario: ScenarioFile,
    pub truth: TruthFile,
}

impl WorldFile {
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ScenarioError> {
        let (src, file) = xface_protocol::scenario::read_source(path.as_ref())?;
        Self::parse(&src, &file)
    }

    pub fn parse(src: &str, file: &str) -> Result<Self, ScenarioError> {
        let scenario = ScenarioFile::parse(src, file)?;
        let doc: TruthDoc =
            toml::from_str(src).map_err(|e| ScenarioError::from_toml(src, file, &e))?;
        let truth = doc.truth.unwrap_or_default();
        truth.validate(src, file)?;
        if truth.placement.kind == PlacementKind::Occupancy && scenario.grid.is_none() {
            return Err(ScenarioError::at(
                src,
                file,
                "truth.placement.kind",
                "\"occupancy\" places survivors by a grid map's occupancy: needs map = \"grid\""
                    .into(),
            ));
        }
        Ok(Self { scenario, truth })
    }

    /// The nominal scenario and the truth of mission `seed` (fixed files ignore the seed).
    pub fn resolve_seeded(&self, seed: u64) -> (Scenario, WorldTruth) {
        let scenario = self.scenario.resolve_seeded(seed);
        let truth = self
            .truth
            .resolve(&scenario, &mut seed::rng(seed, Stream::TruthDraw));
        (scenario, truth)
    }
}

/// Only the `[truth]` table of a file; the other keys are the protocol's to check.
#[derive(Deserialize)]
struct TruthDoc {
    #[serde(default)]
    truth: Option<TruthFile>,
}

/// `[truth]` as written: every key optional, any number may be a range.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthFile {
    pub detection_prob: Option<Param<f64>>,
    pub false_alarm_prob: Option<Param<f64>>,
    #[serde(default)]
    pub placement: PlacementFile,
}

/// `[truth.placement]` as written.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlacementFile {
    #[serde(default)]
    pub kind: PlacementKind,
    pub share: Option<Param<f64>>,
    pub radius: Option<Param<u32>>,
    pub neighbours: Option<Param<u32>>,
    pub count: Option<Param<u32>>,
    pub sigma: Option<Param<f64>>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlacementKind {
    #[default]
    Uniform,
    Rubble,
    Hotspots,
    /// By a real area's occupancy (`map = "grid"`): where people were, weighted by damage.
    Occupancy,
}

/// Where survivors really are.
#[derive(Clone, Debug, PartialEq)]
pub enum Placement {
    /// Uniform over free cells (the nominal model).
    Uniform,
    /// `share` of them within Chebyshev `radius` of dense rubble (obstacle cells with at least
    /// `neighbours` of 8 neighbours blocked, off-grid open); the rest uniform elsewhere.
    Rubble {
        share: f64,
        radius: u32,
        neighbours: u32,
    },
    /// Each survivor picks one of `count` centres, then a free cell with weight
    /// `exp(-d^2 / (2 sigma^2))`.
    Hotspots { count: u32, sigma: f64 },
    /// Distinct free cells drawn with probability in proportion to these weights (a grid
    /// map's occupancy, row-major), without replacement.
    Occupancy(std::sync::Arc<[f64]>),
}

/// The truth of one mission: all ranges drawn.
#[derive(Clone, Debug, PartialEq)]
pub struct WorldTruth {
    /// Base detection probability (kind multipliers apply).
    pub detection_prob: f64,
    pub false_alarm_prob: f64,
    pub placement: Placement,
    /// Kind multipliers, copied from the scenario.
    detection_mult: [f64; 3],
}

impl WorldTruth {
    /// The nominal model taken as true (no `[truth]` table).
    pub fn nominal(s: &Scenario) -> Self {
        Self {
            detection_prob: s.detection_prob,
            false_alarm_prob: s.false_alarm_prob,
            placement: Placement::Uniform,
            detection_mult: AgentKind::ALL.map(|k| s.kind_params(k).detection_mult),
        }
    }

    /// The real detection probability of a `kind` agent's scans (the same expression as
    /// [`Scenario::detection_prob_of`], so a nominal truth is bit-identical to it).
    pub fn detection_prob_of(&self, kind: AgentKind) -> f64 {
        (self.detection_prob * self.detection_mult[kind as usize]).clamp(0.0, 1.0)
    }
}

impl TruthFile {
    fn validate(&self, src: &str, file: &str) -> Result<(), ScenarioError> {
        let fail = |field: &str, reason: String| ScenarioError::at(src, file, field, reason);
        let float = |field: &str, p: Option<Param<f64>>, lo: f64, hi: f64| {
            let Some(p) = p else { return Ok(()) };
            let (a, b) = p.bounds();
            if !(a.is_finite() && b.is_finite()) || a > b || a < lo || b > hi {
                return Err(fail(
                    field,
                    format!("must lie in [{lo}, {hi}] (low <= high), got {p:?}"),
                ));
            }
            Ok(())
        };
        let int = |field: &str, p: Option<Param<u32>>, lo: u32, hi: u32| {
            let Some(p) = p else { return Ok(()) };
            let (a, b) = p.bounds();
            if a > b || a < lo || b > hi {
                return Err(fail(
                    field,
                    format!("must lie in [{lo}, {hi}] (low <= high), got {p:?}"),
                ));
            }
            Ok(())
        };
        float("truth.detection_prob", self.detection_prob, 0.0, 1.0)?;
        float("truth.false_alarm_prob", self.false_alarm_prob, 0.0, 0.5)?;
        let p = &self.placement;
        float("truth.placement.share", p.share, 0.0, 1.0)?;
        int("truth.placement.radius", p.radius, 0, 20)?;
        int("truth.placement.neighbours", p.neighbours, 0, 8)?;
        int("truth.placement.count", p.count, 1, 100)?;
        float("truth.placement.sigma", p.sigma, 0.1, 100.0)?;
        let misplaced = |key: &str, set: bool, kinds: &str| {
            if set {
                Err(fail(
                    &format!("truth.placement.{key}"),
                    format!("applies only to kind = {kinds}"),
                ))
            } else {
                Ok(())
            }
        };
        match p.kind {
            PlacementKind::Uniform => {
                misplaced("share", p.share.is_some(), "\"rubble\"")?;
                misplaced("count", p.count.is_some(), "\"hotspots\"")?;
            }
            PlacementKind::Rubble => {
                misplaced("count", p.count.is_some(), "\"hotspots\"")?;
                misplaced("sigma", p.sigma.is_some(), "\"hotspots\"")?;
            }
            PlacementKind::Hotspots => {
                misplaced("share", p.share.is_some(), "\"rubble\"")?;
                misplaced("radius", p.radius.is_some(), "\"rubble\"")?;
                misplaced("neighbours", p.neighbours.is_some(), "\"rubble\"")?;
            }
            PlacementKind::Occupancy => {
                misplaced("share", p.share.is_some(), "\"rubble\"")?;
                misplaced("radius", p.radius.is_some(), "\"rubble\"")?;
                misplaced("neighbours", p.neighbours.is_some(), "\"rubble\"")?;
                misplaced("count", p.count.is_some(), "\"hotspots\"")?;
                misplaced("sigma", p.sigma.is_some(), "\"hotspots\"")?;
            }
        }
        Ok(())
    }

    /// Draws the ranges; absent keys take the nominal values of `s`.
    pub fn resolve(&self, s: &Scenario, rng: &mut impl Rng) -> WorldTruth {
        let mut t = WorldTruth::nominal(s);
        if let Some(p) = self.detection_prob {
            t.detection_prob = p.draw(rng);
        }
        if let Some(p) = self.false_alarm_prob {
            t.false_alarm_prob = p.draw(rng);
        }
        let p = &self.placement;
        t.placement = match p.kind {
            PlacementKind::Uniform => Placement::Uniform,
            PlacementKind::Rubble => Placement::Rubble {
                share: p.share.map_or(0.7, |v| v.draw(rng)),
                radius: p.radius.map_or(2, |v| v.draw(rng)),
                neighbours: p.neighbours.map_or(5, |v| v.draw(rng)),
            },
            PlacementKind::Hotspots => Placement::Hotspots {
                count: p.count.map_or(3, |v| v.draw(rng)),
                sigma: p.sigma.map_or(3.0, |v| v.draw(rng)),
            },
            // Validation made sure the file has a grid; without one, uniform.
            PlacementKind::Occupancy => match &s.grid {
                Some(g) => Placement::Occupancy(g.occupancy.as_slice().into()),
                None => Placement::Uniform,
            },
        };
        t
    }
}

/// Free cells within Chebyshev `radius` of a dense rubble cell.
pub fn rubble_zone(map: &Map, radius: u32, neighbours: u32) -> Vec<bool> {
    let mut zone =
        xface_protocol::picture::urban::rubble_zone(&map.obstacles, map.dims, radius, neighbours);
    for (z, &o) in zone.iter_mut().zip(&map.obstacles) {
        *z &= !o;
    }
    zone
}

/// Survivors drawn by a [`Placement`], with the densities that drew them.
#[derive(Clone, Debug, PartialEq)]
pub struct Placed {
    /// Survivor cells (row-major indices, sorted).
    pub cells: Vec<usize>,
    /// Expected survivors per cell (what `greedy-truth` takes as its prior): the parts'
    /// sum, at most 0.999.
    pub density: Vec<f64>,
    /// The placement's parts, each its expected survivors per cell: one per hotspot; inside
    /// and outside the rubble zone; one for a uniform placement. `greedy-revealed` learns a
    /// part only once a survivor of it is detected.
    pub parts: Vec<Vec<f64>>,
    /// Per cell, the part whose draw put a survivor there (`None`: no survivor).
    pub part_of: Vec<Option<u32>>,
}

/// Draws `n` survivors by `placement` (see [`Placed`]).
pub fn place(map: &Map, n: usize, placement: &Placement, rng: &mut impl Rng) -> Placed {
    let dims = map.dims;
    let free: Vec<usize> = (0..dims.cells()).filter(|&i| !map.obstacles[i]).collect();
    let n = n.min(free.len());
    let uniform_part = |cells: &[usize], k: usize| {
        let mut part = vec![0.0; dims.cells()];
        if !cells.is_empty() {
            let p = k as f64 / cells.len() as f64;
            for &i in cells {
                part[i] = p;
            }
        }
        part
    };
    let mut part_of = vec![None; dims.cells()];
    let (cells, parts) = match placement {
        Placement::Uniform => {
            let picked = sample_from(&free, n, rng);
            for &i in &picked {
                part_of[i] = Some(0);
            }
            (picked, vec![uniform_part(&free, n)])
        }
        &Placement::Rubble {
            share,
            radius,
            neighbours,
        } => {
            let zone = rubble_zone(map, radius, neighbours);
            let (inside, outside): (Vec<usize>, Vec<usize>) = free.iter().partition(|&&i| zone[i]);
            let k_in = ((share * n as f64).round() as usize).min(inside.len());
            let k_out = (n - k_in).min(outside.len());
            let k_in = n - k_out;
            let mut picked = sample_from(&inside, k_in, rng);
            picked.extend(sample_from(&outside, k_out, rng));
            picked.sort_unstable();
            for &i in &picked {
                part_of[i] = Some(u32::from(!zone[i]));
            }
            let parts = vec![uniform_part(&inside, k_in), uniform_part(&outside, k_out)];
            (picked, parts)
        }
        Placement::Occupancy(weights) => {
            let picked = sample_weighted(&free, weights, n, rng);
            for &i in &picked {
                part_of[i] = Some(0);
            }
            let total: f64 = free.iter().map(|&i| weight_at(weights, i)).sum();
            let mut part = vec![0.0; dims.cells()];
            if total > 0.0 {
                for &i in &free {
                    part[i] = (n as f64 * weight_at(weights, i) / total).min(0.999);
                }
            } else {
                part = uniform_part(&free, n);
            }
            (picked, vec![part])
        }
        &Placement::Hotspots { count, sigma } => {
            let centres = sample_from(&free, (count as usize).max(1), rng);
            let weights: Vec<Vec<f64>> = centres
                .iter()
                .map(|&c| gaussian_weights(dims, &free, c, sigma))
                .collect();
            let mut taken = vec![false; dims.cells()];
            let mut picked = Vec::with_capacity(n);
            while picked.len() < n {
                let j = rng.random_range(0..weights.len());
                let w = &weights[j];
                // A survivor per cell: draw among the free cells not yet taken.
                let total: f64 = free
                    .iter()
                    .zip(w)
                    .filter(|(i, _)| !taken[**i])
                    .map(|(_, w)| w)
                    .sum();
                if total <= 0.0 {
                    break;
                }
                let mut x = rng.random::<f64>() * total;
                let mut chosen = None;
                for (&i, &wi) in free.iter().zip(w) {
                    if taken[i] {
                        continue;
                    }
                    chosen = Some(i);
                    x -= wi;
                    if x <= 0.0 {
                        break;
                    }
                }
                let Some(i) = chosen else { break };
                taken[i] = true;
                part_of[i] = Some(j as u32);
                picked.push(i);
            }
            picked.sort_unstable();
            let per_centre = n as f64 / weights.len() as f64;
            let parts = weights
                .iter()
                .map(|w| {
                    let total: f64 = w.iter().sum();
                    let mut part = vec![0.0; dims.cells()];
                    for (&i, &wi) in free.iter().zip(w) {
                        part[i] = per_centre * wi / total.max(1e-300);
                    }
                    part
                })
                .collect();
            (picked, parts)
        }
    };
    // Summed in part order from 0.0 (capped for overlapping hotspots only), so the density
    // is bit-identical to the one drawn before parts were kept.
    let mut density = vec![0.0; dims.cells()];
    for part in &parts {
        for (d, p) in density.iter_mut().zip(part) {
            *d += p;
        }
    }
    if matches!(placement, Placement::Hotspots { .. }) {
        for d in &mut density {
            *d = d.min(0.999);
        }
    }
    Placed {
        cells,
        density,
        parts,
        part_of,
    }
}

fn weight_at(weights: &[f64], i: usize) -> f64 {
    weights
        .get(i)
        .copied()
        .filter(|w| w.is_finite())
        .unwrap_or(0.0)
        .max(0.0)
}

/// `n` distinct cells of `free`, each drawn with probability in proportion to its weight among
/// those not yet drawn (Efraimidis and Spirakis: the `n` largest `ln(u) / w`); cells of weight
/// 0 only once the weighted ones run out, uniformly.
fn sample_weighted(free: &[usize], weights: &[f64], n: usize, rng: &mut impl Rng) -> Vec<usize> {
    let mut keyed: Vec<(f64, usize)> = Vec::with_capacity(free.len());
    let mut rest = Vec::new();
    for &i in free {
        let u: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
        let w = weight_at(weights, i);
        if w > 0.0 {
            keyed.push((u.ln() / w, i));
        } else {
            rest.push(i);
        }
    }
    keyed.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut picked: Vec<usize> = keyed.iter().take(n).map(|&(_, i)| i).collect();
    if picked.len() < n {
        picked.extend(sample_from(&rest, n - picked.len(), rng));
    }
    picked.sort_unstable();
    picked
}

/// `exp(-d^2 / (2 sigma^2))` from `centre` for each of `free`, `d` Euclidean in cells.
fn gaussian_weights(dims: Dims, free: &[usize], centre: usize, sigma: f64) -> Vec<f64> {
    let c = dims.cell(centre);
    free.iter()
        .map(|&i| {
            let f = dims.cell(i);
            let dx = f64::from(f.x) - f64::from(c.x);
            let dy = f64::from(f.y) - f64::from(c.y);
            (-(dx * dx + dy * dy) / (2.0 * sigma * sigma)).exp()
        })
        .collect()
}

/// Picks `n` distinct entries of `cells` uniformly, sorted.
fn sample_from<R: Rng + ?Sized>(cells: &[usize], n: usize, rng: &mut R) -> Vec<usize> {
    let n = n.min(cells.len());
    let mut picked: Vec<usize> = index::sample(rng, cells.len(), n)
        .into_iter()
        .map(|k| cells[k])
        .collect();
    picked.sort_unstable();
    picked
}

#[cfg(test)]
mod tests {
    use super::*;
    use xface_protocol::picture::grid::Cell;

    const BASE: &str = "name = \"t\"\nwidth = 30\nheight = 30\nhours = 6.0\nsurvivors = 30\n\
        detection_prob = 0.7\nscan_requirement = 3\nscan_range = 2\nobstacle_ratio = 0.3\n\
        [agents]\nresponder = 4\n";

    fn parse(extra: &str) -> Result<WorldFile, ScenarioError> {
        WorldFile::parse(&format!("{BASE}{extra}"), "t.toml")
    }

    /// Occupancy placement: survivors in proportion to the grid's weights, never where the
    /// weight is 0 while weighted cells remain, and only on a grid map.
    #[test]
    fn occupancy_places_survivors_where_the_people_were() {
        let row = |heavy: bool| {
            let cells: Vec<String> = (0..20)
                .map(|x| {
                    if heavy && x < 5 {
                        "9.0"
                    } else if x < 10 {
                        "1.0"
                    } else {
                        "0.0"
                    }
                    .to_owned()
                })
                .collect();
            format!("[{}]", cells.join(", "))
        };
        let rows: Vec<String> = (0..20).map(|y| row(y < 5)).collect();
        let grid = format!(
            "name = \"o\"\nmap = \"grid\"\nwidth = 20\nheight = 20\nhours = 2.0\nsurvivors = 40\n\
             detection_prob = 0.7\nscan_requirement = 2\nscan_range = 1\n[agents]\nresponder = 2\n\
             [grid]\nrows = [{}]\noccupancy = [{}]\n[truth.placement]\nkind = \"occupancy\"\n",
            vec![format!("\"{}\"", ".".repeat(20)); 20].join(", "),
            rows.join(", ")
        );
        let f = WorldFile::parse(&grid, "o.toml").unwrap();
        let (mut heavy, mut light, mut empty) = (0, 0, 0);
        for seed in 0..20 {
            let (s, t) = f.resolve_seeded(seed);
            let map = Map::generate(&s, seed).unwrap();
            let placed = place(
                &map,
                40,
                &t.placement,
                &mut seed::rng(seed, Stream::Survivors),
            );
            assert_eq!(placed.cells.len(), 40);
            for &i in &placed.cells {
                let (x, y) = (i % 20, i / 20);
                match (x < 5 && y < 5, x < 10) {
                    (true, _) => heavy += 1,
                    (false, true) => light += 1,
                    _ => empty += 1,
                }
            }
            let total: f64 = placed.density.iter().sum();
            assert!((total - 40.0).abs() < 1.0, "{total}");
        }
        // Weight 9 on 25 cells against 1 on 175: 56 % of the weight, and sampling without
        // replacement flattens it a little.
        assert_eq!(empty, 0);
        let share = f64::from(heavy) / f64::from(heavy + light);
        assert!((0.35..0.6).contains(&share), "{share}");
        let bad = BASE.to_owned() + "[truth.placement]\nkind = \"occupancy\"\n";
        let e = WorldFile::parse(&bad, "t.toml").unwrap_err().to_string();
        assert!(e.contains("needs map = \"grid\""), "{e}");
    }

    #[test]
    fn no_truth_table_is_the_nominal_model() {
        let f = parse("").unwrap();
        let (s, t) = f.resolve_seeded(1);
        assert_eq!(t, WorldTruth::nominal(&s));
        assert_eq!(
            t.detection_prob_of(AgentKind::Drone),
            s.detection_prob_of(AgentKind::Drone)
        );
    }

    #[test]
    fn truth_keys_parse_draw_and_leave_the_nominal_draw_alone() {
        let f = parse(
            "\n[truth]\ndetection_prob = [0.3, 0.5]\nfalse_alarm_prob = 0.04\n\
             [truth.placement]\nkind = \"rubble\"\nshare = 0.7\n",
        )
        .unwrap();
        let (s, t) = f.resolve_seeded(4);
        assert!((0.3..=0.5).contains(&t.detection_prob));
        assert_eq!(t.false_alarm_prob, 0.04);
        assert!(matches!(
            t.placement,
            Placement::Rubble {
                radius: 2,
                neighbours: 5,
                ..
            }
        ));
        assert_eq!(s, parse("").unwrap().resolve_seeded(4).0);
    }

    #[test]
    fn bad_truth_is_named_with_its_line() {
        let e = parse("\n[truth]\nfalse_alarm_prob = 0.9\n").unwrap_err();
        assert!(
            e.to_string()
                .contains(":14: field `truth.false_alarm_prob`"),
            "{e}"
        );
        let e = parse("\n[truth]\ndetection_probability = 0.5\n").unwrap_err();
        assert!(e.to_string().contains("truth.detection_probability"), "{e}");
        let e = parse("\n[truth.placement]\nkind = \"uniform\"\nshare = 0.5\n").unwrap_err();
        assert!(e.to_string().contains("truth.placement.share"), "{e}");
        let e = parse("\n[truth.placement]\nkind = \"volcano\"\n").unwrap_err();
        assert!(e.to_string().contains("truth.placement.kind"), "{e}");
    }

    fn map() -> Map {
        let f = parse("").unwrap();
        Map::generate(&f.scenario.resolve_seeded(0), 3).unwrap()
    }

    #[test]
    fn rubble_placement_puts_its_share_in_the_zone() {
        let map = map();
        let zone = rubble_zone(&map, 2, 5);
        let p = Placement::Rubble {
            share: 0.7,
            radius: 2,
            neighbours: 5,
        };
        let mut rng = seed::rng(1, Stream::Survivors);
        let Placed {
            cells: picked,
            density,
            ..
        } = place(&map, 30, &p, &mut rng);
        assert_eq!(picked.len(), 30);
        let inside = picked.iter().filter(|&&i| zone[i]).count();
        assert_eq!(inside, 21);
        assert!((density.iter().sum::<f64>() - 30.0).abs() < 1e-9);
        assert!(picked.iter().all(|&i| !map.obstacles[i]));
    }

    #[test]
    fn hotspots_cluster_and_never_share_a_cell() {
        let map = map();
        let p = Placement::Hotspots {
            count: 2,
            sigma: 2.0,
        };
        let mut rng = seed::rng(2, Stream::Survivors);
        let Placed {
            cells: picked,
            density,
            ..
        } = place(&map, 30, &p, &mut rng);
        assert_eq!(picked.len(), 30);
        let mut sorted = picked.clone();
        sorted.dedup();
        assert_eq!(sorted.len(), 30);
        // Clustered: the mean distance to the nearest other survivor is small.
        let d: f64 = picked
            .iter()
            .map(|&a| {
                picked
                    .iter()
                    .filter(|&&b| b != a)
                    .map(|&b| map.dims.cell(a).manhattan(map.dims.cell(b)))
                    .min()
                    .unwrap_or(0) as f64
            })
            .sum::<f64>()
            / 30.0;
        assert!(d < 2.0, "{d}");
        assert!(density.iter().all(|&x| (0.0..1.0).contains(&x)));
        let _ = Cell::new(0, 0);
    }
}
