//! Scenario files (TOML): parsing, validation and per-episode drawing of training ranges.
//!
//! A [`ScenarioFile`] is what is on disk; any number may be a range `[low, high]` (training
//! files), drawn uniformly per episode by [`ScenarioFile::resolve`] into a concrete
//! [`Scenario`]. Unknown keys are rejected, and every error names the file, the field and the
//! line (docs/file-formats.md, "Scenario files").
//!
//! The file's top level is the team's nominal model. The `[truth]` table (what the world
//! really is) is accepted here only so the same file loads everywhere, and is then thrown
//! away unread: [`TruthTable`] keeps no contents, so nothing built on this crate (the core,
//! the agents' belief, every non-evaluation policy) can reach the truth. Only
//! `xface-scenarios` parses it, from the file's text.

use std::path::Path;

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::picture::grid::{Cell, Dims};
use crate::picture::terrain::{Terrain, TerrainGrid};

/// Largest accepted grid side, so that maps stay small enough to generate and send.
pub const MAX_SIDE: u32 = 256;
/// Largest accepted team.
pub const MAX_AGENTS: u32 = 64;
/// Largest accepted mission length in ticks.
pub const MAX_TICKS: u32 = 1_000_000;

/// A scenario error, naming where the problem is.
#[derive(Debug, Error)]
pub enum ScenarioError {
    #[error("{file}: cannot read")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}:{line}: field `{field}`: {reason}")]
    Invalid {
        file: String,
        line: usize,
        field: String,
        reason: String,
    },
}

/// A scenario file's text and the name its errors give it.
pub fn read_source(path: &Path) -> Result<(String, String), ScenarioError> {
    let file = path.display().to_string();
    match std::fs::read_to_string(path) {
        Ok(src) => Ok((src, file)),
        Err(source) => Err(ScenarioError::Io { file, source }),
    }
}

impl ScenarioError {
    /// An invalid `field` (table-qualified) of the file `file` whose text is `src`, at the
    /// line where the field is set. Other parsers of scenario files (the world's `[truth]`)
    /// report through this, so every error reads alike.
    pub fn at(src: &str, file: &str, field: &str, reason: String) -> Self {
        ScenarioError::Invalid {
            file: file.to_string(),
            line: line_of_field(src, field).unwrap_or(1),
            field: field.to_string(),
            reason,
        }
    }

    /// A TOML syntax or type error of `src`, with its line and field.
    pub fn from_toml(src: &str, file: &str, e: &toml::de::Error) -> Self {
        let msg = e.message().to_string();
        let line = e.span().map(|s| line_of_offset(src, s.start)).unwrap_or(1);
        let field = backticked(&msg)
            .filter(|_| msg.starts_with("unknown field") || msg.starts_with("missing field"))
            .map(|f| qualify(src, line, f))
            .or_else(|| key_at_line(src, line))
            .unwrap_or_else(|| "?".to_string());
        let line = if msg.starts_with("unknown field") {
            line_of_field(src, &field).unwrap_or(line)
        } else {
            line
        };
        ScenarioError::Invalid {
            file: file.to_string(),
            line,
            field,
            reason: msg.trim().replace('\n', " "),
        }
    }
}

/// A number fixed in the file, or a `[low, high]` range drawn per episode.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Param<T> {
    Fixed(T),
    Range([T; 2]),
}

impl<T: Copy + PartialOrd> Param<T> {
    pub fn bounds(&self) -> (T, T) {
        match *self {
            Param::Fixed(v) => (v, v),
            Param::Range([lo, hi]) => (lo, hi),
        }
    }
}

impl Param<f64> {
    pub fn draw(&self, rng: &mut impl Rng) -> f64 {
        match *self {
            Param::Fixed(v) => v,
            Param::Range([lo, hi]) if lo < hi => rng.random_range(lo..=hi),
            Param::Range([lo, _]) => lo,
        }
    }
}

impl Param<u32> {
    pub fn draw(&self, rng: &mut impl Rng) -> u32 {
        match *self {
            Param::Fixed(v) => v,
            Param::Range([lo, hi]) if lo < hi => rng.random_range(lo..=hi),
            Param::Range([lo, _]) => lo,
        }
    }
}

/// The kinds of agent (docs/file-formats.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AgentKind {
    /// Walks; the battery lasts the mission.
    Responder,
    /// Flies over obstacles; drains fast; sees less well.
    Drone,
    /// Walks; medium drain.
    Robot,
}

impl AgentKind {
    pub const ALL: [AgentKind; 3] = [AgentKind::Responder, AgentKind::Drone, AgentKind::Robot];

    pub fn as_str(self) -> &'static str {
        match self {
            AgentKind::Responder => "responder",
            AgentKind::Drone => "drone",
            AgentKind::Robot => "robot",
        }
    }

    /// The documented defaults: a responder uses 3 % of its battery an hour (a 24 h mission
    /// leaves 28 %), a robot 8 % (12.5 h), a drone 25 % (4 h); a drone's thermal view from
    /// altitude detects with 0.85 of the scenario's probability.
    pub fn default_params(self) -> KindParams {
        match self {
            AgentKind::Responder => KindParams {
                drain_per_hour: 0.03,
                detection_mult: 1.0,
                flying: false,
            },
            AgentKind::Robot => KindParams {
                drain_per_hour: 0.08,
                detection_mult: 1.0,
                flying: false,
            },
            AgentKind::Drone => KindParams {
                drain_per_hour: 0.25,
                detection_mult: 0.85,
                flying: true,
            },
        }
    }
}

impl std::str::FromStr for AgentKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        AgentKind::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| format!("unknown agent kind `{s}` (expected responder, drone or robot)"))
    }
}

impl std::fmt::Display for AgentKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Per-kind behaviour. Battery is a fraction in [0, 1]; it drains per tick whatever the
/// agent does, and an agent at 0 stops.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct KindParams {
    pub drain_per_hour: f64,
    pub detection_mult: f64,
    pub flying: bool,
}

/// Optional overrides of a kind's parameters (`[kinds.drone]` tables).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KindOverride {
    pub drain_per_hour: Option<f64>,
    pub detection_mult: Option<f64>,
    pub flying: Option<bool>,
}

/// `[kinds]`: overrides per kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KindOverrides {
    pub responder: Option<KindOverride>,
    pub drone: Option<KindOverride>,
    pub robot: Option<KindOverride>,
}

/// `[agents]`: how many of each kind.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentCounts {
    #[serde(default = "zero")]
    pub responder: Param<u32>,
    #[serde(default = "zero")]
    pub drone: Param<u32>,
    #[serde(default = "zero")]
    pub robot: Param<u32>,
}

fn zero() -> Param<u32> {
    Param::Fixed(0)
}
fn default_cell_m() -> Param<f64> {
    Param::Fixed(20.0)
}
fn default_speed() -> Param<f64> {
    Param::Fixed(1.0)
}
fn default_false_alarm() -> Param<f64> {
    Param::Fixed(0.0)
}
fn default_scan_s() -> Param<f64> {
    Param::Fixed(120.0)
}

/// How the obstacles are laid out (`map = "..."`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MapKind {
    /// Obstacles placed uniformly at random (the original generator).
    #[default]
    Scatter,
    /// Rectangular buildings on a block grid separated by streets, rubble along their edges.
    Urban,
    /// A real area cell by cell (the `[grid]` table, as `xface-core map import` writes it).
    Grid,
}

/// `[grid]`: a real area's cells (`map = "grid"`), see [`crate::picture::terrain`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridTable {
    /// One string per row, row y = 0 first, one class letter per cell.
    pub rows: Vec<String>,
    /// Expected people trapped per cell, one array per row (default: the same everywhere).
    #[serde(default)]
    pub occupancy: Option<Vec<Vec<f64>>>,
}

/// The `[truth]` table, accepted and dropped: it holds nothing, so no code that reads a
/// scenario through this crate can learn the truth (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct TruthTable;

impl<'de> Deserialize<'de> for TruthTable {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        serde::de::IgnoredAny::deserialize(d)?;
        Ok(TruthTable)
    }
}

/// `[geo]`: where the grid lies on Earth (WGS84).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geo {
    /// Latitude and longitude (degrees) of the centre of cell (0, 0).
    pub origin: [f64; 2],
    /// 0: +x east, +y south; positive turns the grid clockwise about the origin.
    #[serde(default)]
    pub rotation_deg: f64,
}

fn default_confirm_posterior() -> f64 {
    crate::picture::confirm::DEFAULT_CONFIRM_POSTERIOR
}

fn no_obstacles() -> Param<f64> {
    Param::Fixed(0.0)
}

fn default_building_cells() -> [u32; 2] {
    [3, 6]
}
fn default_street_cells() -> Param<u32> {
    Param::Fixed(1)
}

/// A scenario file as written on disk (the keys of docs/file-formats.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    pub name: String,
    pub width: Param<u32>,
    pub height: Param<u32>,
    #[serde(default = "default_cell_m")]
    pub cell_m: Param<f64>,
    #[serde(default = "default_speed")]
    pub speed_mps: Param<f64>,
    pub hours: Param<f64>,
    pub survivors: Param<u32>,
    /// The commander's estimate for the prior; defaults to `survivors`.
    #[serde(default)]
    pub expected_survivors: Option<Param<f64>>,
    pub detection_prob: Param<f64>,
    #[serde(default = "default_false_alarm")]
    pub false_alarm_prob: Param<f64>,
    pub scan_requirement: Param<u32>,
    /// The posterior a confirmation needs besides `scan_requirement` positives, in (0.5, 1).
    #[serde(default = "default_confirm_posterior")]
    pub confirm_posterior: f64,
    pub scan_range: Param<u32>,
    #[serde(default = "default_scan_s")]
    pub scan_s: Param<f64>,
    /// Share of obstacle cells (generated maps; a `grid` map's come from its cells).
    #[serde(default = "no_obstacles")]
    pub obstacle_ratio: Param<f64>,
    #[serde(default)]
    pub base: [u32; 2],
    pub agents: AgentCounts,
    #[serde(default)]
    pub kinds: KindOverrides,
    /// Obstacle layout.
    #[serde(default)]
    pub map: MapKind,
    /// Urban maps: building side lengths in cells, drawn per building.
    #[serde(default = "default_building_cells")]
    pub building_cells: [u32; 2],
    /// Urban maps: street width in cells.
    #[serde(default = "default_street_cells")]
    pub street_cells: Param<u32>,
    /// What the world really is; dropped unread here (module docs).
    #[serde(default)]
    pub truth: Option<TruthTable>,
    #[serde(default)]
    pub geo: Option<Geo>,
    #[serde(default)]
    pub grid: Option<GridTable>,
}

/// A concrete scenario: every range drawn, everything validated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    pub name: String,
    pub width: u16,
    pub height: u16,
    pub cell_m: f64,
    pub speed_mps: f64,
    pub hours: f64,
    pub survivors: u32,
    pub expected_survivors: f64,
    pub detection_prob: f64,
    pub false_alarm_prob: f64,
    pub scan_requirement: u32,
    /// See [`ScenarioFile::confirm_posterior`].
    pub confirm_posterior: f64,
    pub scan_range: u32,
    pub scan_s: f64,
    pub obstacle_ratio: f64,
    pub base: Cell,
    /// The team in agent-index order: responders, then drones, then robots.
    pub agents: Vec<AgentKind>,
    /// Parameters of each kind, `[responder, drone, robot]`, overrides applied.
    pub kinds: [KindParams; 3],
    pub map: MapKind,
    /// Urban maps: building sides `[low, high]` in cells.
    pub building_cells: [u32; 2],
    /// Urban maps: street width in cells.
    pub street_cells: u32,
    pub geo: Option<Geo>,
    /// Grid maps: the area's cells (shared: evaluation clones scenarios per mission).
    pub grid: Option<std::sync::Arc<TerrainGrid>>,
}

impl Scenario {
    pub fn dims(&self) -> Dims {
        Dims::new(self.width, self.height)
    }

    /// Seconds per tick: the time to walk one cell.
    pub fn tick_s(&self) -> f64 {
        self.cell_m / self.speed_mps
    }

    /// Mission length in ticks (6 h at 20 s = 1080).
    pub fn mission_ticks(&self) -> u32 {
        (self.hours * 3600.0 / self.tick_s()).round() as u32
    }

    /// Ticks an active scan keeps the agent busy (`scan_s` rounded up, at least one).
    pub fn scan_ticks(&self) -> u32 {
        ((self.scan_s / self.tick_s()).ceil() as u32).max(1)
    }

    /// Number of obstacle cells the map holds.
    pub fn obstacle_count(&self) -> usize {
        if let Some(g) = &self.grid {
            return g.blocked.iter().filter(|&&b| b).count();
        }
        let cells = self.dims().cells();
        ((self.obstacle_ratio * cells as f64).round() as usize).min(cells.saturating_sub(1))
    }

    /// Number of free cells.
    pub fn free_cells(&self) -> usize {
        self.dims().cells() - self.obstacle_count()
    }

    /// The prior P(survivor) of every free cell: `expected_survivors / free cells`, capped below 1.
    pub fn prior(&self) -> f64 {
        (self.expected_survivors / self.free_cells() as f64).clamp(0.0, 0.999)
    }

    pub fn kind_params(&self, kind: AgentKind) -> KindParams {
        self.kinds[kind as usize]
    }

    /// The detection probability of one scan by an agent of `kind`.
    pub fn detection_prob_of(&self, kind: AgentKind) -> f64 {
        (self.detection_prob * self.kind_params(kind).detection_mult).clamp(0.0, 1.0)
    }

    /// When the team calls a cell confirmed.
    pub fn confirm_rule(&self) -> crate::picture::confirm::ConfirmRule {
        crate::picture::confirm::ConfirmRule::new(self.scan_requirement, self.confirm_posterior)
    }

    /// Hours to ticks, for metrics.
    pub fn hours_to_ticks(&self, hours: f64) -> u32 {
        (hours * 3600.0 / self.tick_s()).round() as u32
    }
}

impl ScenarioFile {
    /// Reads and validates a scenario file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ScenarioError> {
        let (src, file) = read_source(path.as_ref())?;
        Self::parse(&src, &file)
    }

    /// Parses and validates `src`; `file` names it in errors.
    pub fn parse(src: &str, file: &str) -> Result<Self, ScenarioError> {
        let parsed: ScenarioFile =
            toml::from_str(src).map_err(|e| ScenarioError::from_toml(src, file, &e))?;
        parsed.validate(src, file)?;
        Ok(parsed)
    }

    /// True when no value is a range (an evaluation file).
    pub fn is_fixed(&self) -> bool {
        let ints = [
            self.width,
            self.height,
            self.survivors,
            self.scan_requirement,
            self.scan_range,
            self.agents.responder,
            self.agents.drone,
            self.agents.robot,
            self.street_cells,
        ];
        let floats = [
            Some(self.cell_m),
            Some(self.speed_mps),
            Some(self.hours),
            self.expected_survivors,
            Some(self.detection_prob),
            Some(self.false_alarm_prob),
            Some(self.scan_s),
            Some(self.obstacle_ratio),
        ];
        ints.iter().all(|p| matches!(p, Param::Fixed(_)))
            && floats
                .iter()
                .flatten()
                .all(|p| matches!(p, Param::Fixed(_)))
    }

    /// Draws every range (uniformly, integers stay integers) into a concrete scenario. Fixed
    /// files ignore `rng`.
    pub fn resolve(&self, rng: &mut impl Rng) -> Scenario {
        let mut kinds = AgentKind::ALL.map(AgentKind::default_params);
        for (kind, ov) in [
            (AgentKind::Responder, self.kinds.responder),
            (AgentKind::Drone, self.kinds.drone),
            (AgentKind::Robot, self.kinds.robot),
        ] {
            if let Some(ov) = ov {
                let k = &mut kinds[kind as usize];
                k.drain_per_hour = ov.drain_per_hour.unwrap_or(k.drain_per_hour);
                k.detection_mult = ov.detection_mult.unwrap_or(k.detection_mult);
                k.flying = ov.flying.unwrap_or(k.flying);
            }
        }
        let width = self.width.draw(rng) as u16;
        let height = self.height.draw(rng) as u16;
        let survivors = self.survivors.draw(rng);
        let mut agents = Vec::new();
        for (kind, n) in [
            (AgentKind::Responder, self.agents.responder),
            (AgentKind::Drone, self.agents.drone),
            (AgentKind::Robot, self.agents.robot),
        ] {
            agents.extend(std::iter::repeat_n(kind, n.draw(rng) as usize));
        }
        let mut s = Scenario {
            name: self.name.clone(),
            width,
            height,
            cell_m: self.cell_m.draw(rng),
            speed_mps: self.speed_mps.draw(rng),
            hours: self.hours.draw(rng),
            survivors,
            expected_survivors: f64::from(survivors),
            detection_prob: self.detection_prob.draw(rng),
            false_alarm_prob: self.false_alarm_prob.draw(rng),
            scan_requirement: self.scan_requirement.draw(rng),
            confirm_posterior: self.confirm_posterior,
            scan_range: self.scan_range.draw(rng),
            scan_s: self.scan_s.draw(rng),
            obstacle_ratio: self.obstacle_ratio.draw(rng),
            base: Cell::new(self.base[0] as u16, self.base[1] as u16),
            agents,
            kinds,
            map: self.map,
            building_cells: self.building_cells,
            street_cells: 1,
            geo: self.geo,
            grid: self
                .grid
                .as_ref()
                .map(|g| std::sync::Arc::new(terrain_grid(g, width, height, self.base))),
        };
        if let Some(e) = &self.expected_survivors {
            s.expected_survivors = e.draw(rng);
        }
        if let Some(g) = &s.grid {
            s.obstacle_ratio =
                g.blocked.iter().filter(|&&b| b).count() as f64 / g.blocked.len() as f64;
        }
        // Drawn after every older key, so files without the urban keys draw as before.
        if self.map == MapKind::Urban {
            s.street_cells = self.street_cells.draw(rng);
        }
        // A team of zero (possible only with ranges starting at 0) still gets one responder.
        if s.agents.is_empty() {
            s.agents.push(AgentKind::Responder);
        }
        // Validation bounded the worst case so that this always holds; keep it total anyway.
        s.survivors = s.survivors.min(s.free_cells() as u32);
        s
    }

    /// Resolves a fixed (evaluation) file without randomness, or draws with the scenario
    /// stream of `seed`.
    pub fn resolve_seeded(&self, seed: u64) -> Scenario {
        self.resolve(&mut crate::seed::rng(
            seed,
            crate::seed::Stream::ScenarioDraw,
        ))
    }

    fn validate(&self, src: &str, file: &str) -> Result<(), ScenarioError> {
        let fail = |field: &str, reason: String| ScenarioError::at(src, file, field, reason);
        let int = |field: &str, p: Param<u32>, lo: u32, hi: u32| {
            let (a, b) = p.bounds();
            if a > b {
                return Err(fail(field, format!("range [{a}, {b}] has low above high")));
            }
            if a < lo || b > hi {
                return Err(fail(field, format!("must lie in [{lo}, {hi}], got {p:?}")));
            }
            Ok(())
        };
        let float = |field: &str, p: Param<f64>, lo: f64, hi: f64, open_low: bool| {
            let (a, b) = p.bounds();
            if !a.is_finite() || !b.is_finite() {
                return Err(fail(field, "must be a finite number".into()));
            }
            if a > b {
                return Err(fail(field, format!("range [{a}, {b}] has low above high")));
            }
            let low_ok = if open_low { a > lo } else { a >= lo };
            if !low_ok || b > hi {
                let open = if open_low { "(" } else { "[" };
                return Err(fail(
                    field,
                    format!("must lie in {open}{lo}, {hi}], got {p:?}"),
                ));
            }
            Ok(())
        };
        if self.name.trim().is_empty() {
            return Err(fail("name", "must not be empty".into()));
        }
        int("width", self.width, 2, MAX_SIDE)?;
        int("height", self.height, 2, MAX_SIDE)?;
        float("cell_m", self.cell_m, 0.0, 1000.0, true)?;
        float("speed_mps", self.speed_mps, 0.0, 100.0, true)?;
        float("hours", self.hours, 0.0, 168.0, true)?;
        int("survivors", self.survivors, 0, 100_000)?;
        if let Some(e) = self.expected_survivors {
            float("expected_survivors", e, 0.0, 100_000.0, false)?;
        }
        float("detection_prob", self.detection_prob, 0.0, 1.0, true)?;
        float("false_alarm_prob", self.false_alarm_prob, 0.0, 0.5, false)?;
        int("scan_requirement", self.scan_requirement, 1, 50)?;
        let c = self.confirm_posterior;
        if !(c.is_finite() && c > 0.5 && c < 1.0) {
            return Err(fail(
                "confirm_posterior",
                format!("must lie in (0.5, 1), got {c}"),
            ));
        }
        int("scan_range", self.scan_range, 0, 10)?;
        float("scan_s", self.scan_s, 0.0, 3600.0, false)?;
        float("obstacle_ratio", self.obstacle_ratio, 0.0, 0.7, false)?;
        int("agents.responder", self.agents.responder, 0, MAX_AGENTS)?;
        int("agents.drone", self.agents.drone, 0, MAX_AGENTS)?;
        int("agents.robot", self.agents.robot, 0, MAX_AGENTS)?;
        let total_hi = self.agents.responder.bounds().1
            + self.agents.drone.bounds().1
            + self.agents.robot.bounds().1;
        let total_lo = self.agents.responder.bounds().0
            + self.agents.drone.bounds().0
            + self.agents.robot.bounds().0;
        if total_hi == 0 {
            return Err(fail("agents", "the team needs at least one agent".into()));
        }
        if total_lo > MAX_AGENTS {
            return Err(fail(
                "agents",
                format!("at most {MAX_AGENTS} agents in all"),
            ));
        }
        for (name, ov) in [
            ("kinds.responder", self.kinds.responder),
            ("kinds.drone", self.kinds.drone),
            ("kinds.robot", self.kinds.robot),
        ] {
            let Some(ov) = ov else { continue };
            if let Some(d) = ov.drain_per_hour {
                float(
                    &format!("{name}.drain_per_hour"),
                    Param::Fixed(d),
                    0.0,
                    100.0,
                    false,
                )?;
            }
            if let Some(m) = ov.detection_mult {
                float(
                    &format!("{name}.detection_mult"),
                    Param::Fixed(m),
                    0.0,
                    1.0,
                    true,
                )?;
            }
        }
        let [b_lo, b_hi] = self.building_cells;
        if b_lo == 0 || b_lo > b_hi || b_hi > MAX_SIDE {
            return Err(fail(
                "building_cells",
                format!(
                    "must be [low, high] with 1 <= low <= high <= {MAX_SIDE}, got [{b_lo}, {b_hi}]"
                ),
            ));
        }
        int("street_cells", self.street_cells, 1, 10)?;
        if let Some(geo) = self.geo {
            let [lat, lon] = geo.origin;
            let lat_ok = lat.is_finite() && (-90.0..=90.0).contains(&lat);
            let lon_ok = lon.is_finite() && (-180.0..=180.0).contains(&lon);
            if !(lat_ok && lon_ok) {
                return Err(fail(
                    "geo.origin",
                    format!(
                        "must be [lat, lon] in degrees, lat in [-90, 90], lon in [-180, 180], got [{lat}, {lon}]"
                    ),
                ));
            }
            if !geo.rotation_deg.is_finite() {
                return Err(fail("geo.rotation_deg", "must be a finite number".into()));
            }
        }
        self.validate_grid(&fail)?;
        // Cross-field checks on the extremes of every range.
        let (w_lo, _) = self.width.bounds();
        let (h_lo, _) = self.height.bounds();
        if self.base[0] >= w_lo || self.base[1] >= h_lo {
            return Err(fail(
                "base",
                format!(
                    "[{}, {}] lies outside the {w_lo}x{h_lo} grid",
                    self.base[0], self.base[1]
                ),
            ));
        }
        let min_cells = f64::from(w_lo) * f64::from(h_lo);
        let max_ratio = self.obstacle_ratio.bounds().1;
        let min_free = (min_cells - (max_ratio * min_cells).round()).max(1.0);
        if f64::from(self.survivors.bounds().1) > min_free {
            return Err(fail(
                "survivors",
                format!(
                    "up to {} survivors do not fit in as few as {min_free} free cells",
                    self.survivors.bounds().1
                ),
            ));
        }
        let (cell_hi, speed_lo, hours_hi) = (
            self.cell_m.bounds().1,
            self.speed_mps.bounds().0,
            self.hours.bounds().1,
        );
        let (cell_lo, speed_hi) = (self.cell_m.bounds().0, self.speed_mps.bounds().1);
        let max_ticks = hours_hi * 3600.0 / (cell_lo / speed_hi);
        if max_ticks > f64::from(MAX_TICKS) {
            return Err(fail(
                "hours",
                format!("the mission may last {max_ticks:.0} ticks, more than {MAX_TICKS}"),
            ));
        }
        let _ = (cell_hi, speed_lo);
        Ok(())
    }
}

/// The `[grid]` table as a validated grid (validation checked the shape, letters and values).
fn terrain_grid(g: &GridTable, width: u16, height: u16, base: [u32; 2]) -> TerrainGrid {
    let dims = Dims::new(width, height);
    let cells: Vec<Terrain> = g
        .rows
        .iter()
        .flat_map(|r| {
            r.chars()
                .map(|c| Terrain::from_letter(c).unwrap_or(Terrain::Open))
        })
        .collect();
    let occupancy = match &g.occupancy {
        Some(rows) => rows.iter().flatten().copied().collect(),
        None => vec![1.0; cells.len()],
    };
    TerrainGrid::new(
        cells,
        occupancy,
        dims,
        Cell::new(base[0] as u16, base[1] as u16),
    )
}

impl ScenarioFile {
    fn validate_grid(
        &self,
        fail: &dyn Fn(&str, String) -> ScenarioError,
    ) -> Result<(), ScenarioError> {
        let Some(g) = &self.grid else {
            if self.map == MapKind::Grid {
                return Err(fail("map", "map = \"grid\" needs a [grid] table".into()));
            }
            return Ok(());
        };
        if self.map != MapKind::Grid {
            return Err(fail("grid", "a [grid] table needs map = \"grid\"".into()));
        }
        let (Param::Fixed(w), Param::Fixed(h)) = (self.width, self.height) else {
            return Err(fail(
                "width",
                "a grid map's width and height are fixed numbers".into(),
            ));
        };
        if g.rows.len() != h as usize {
            return Err(fail(
                "grid.rows",
                format!("{} rows for a height of {h}", g.rows.len()),
            ));
        }
        for (y, row) in g.rows.iter().enumerate() {
            if row.chars().count() != w as usize {
                return Err(fail(
                    "grid.rows",
                    format!(
                        "row {y} has {} cells for a width of {w}",
                        row.chars().count()
                    ),
                ));
            }
            if let Some(c) = row.chars().find(|&c| Terrain::from_letter(c).is_none()) {
                return Err(fail(
                    "grid.rows",
                    format!("row {y}: `{c}` is no class letter (. r b d x w)"),
                ));
            }
        }
        if let Some(occ) = &g.occupancy {
            if occ.len() != h as usize || occ.iter().any(|r| r.len() != w as usize) {
                return Err(fail(
                    "grid.occupancy",
                    format!("must be {h} rows of {w} numbers"),
                ));
            }
            if occ.iter().flatten().any(|v| !v.is_finite() || *v < 0.0) {
                return Err(fail(
                    "grid.occupancy",
                    "every value must be a finite number >= 0".into(),
                ));
            }
        }
        let [bx, by] = self.base;
        if let Some(c) = g
            .rows
            .get(by as usize)
            .and_then(|r| r.chars().nth(bx as usize))
            && Terrain::from_letter(c).is_some_and(Terrain::blocks_ground)
        {
            return Err(fail("base", format!("[{bx}, {by}] is water")));
        }
        Ok(())
    }
}

fn line_of_offset(src: &str, offset: usize) -> usize {
    src[..offset.min(src.len())].matches('\n').count() + 1
}

fn backticked(msg: &str) -> Option<&str> {
    let start = msg.find('`')? + 1;
    let len = msg[start..].find('`')?;
    Some(&msg[start..start + len])
}

/// The table header in force at `line` (1-based), e.g. `agents` or `kinds.drone`.
fn table_at_line(src: &str, line: usize) -> Option<String> {
    src.lines()
        .take(line)
        .filter_map(|l| {
            let t = l.trim();
            t.strip_prefix('[')
                .and_then(|r| r.split(']').next())
                .map(|h| h.trim().to_string())
        })
        .last()
}

/// `key` qualified by the table in force at `line`.
fn qualify(src: &str, line: usize, key: &str) -> String {
    match table_at_line(src, line) {
        Some(t) if !t.is_empty() => format!("{t}.{key}"),
        _ => key.to_string(),
    }
}

/// The (qualified) key assigned on `line`, if any.
fn key_at_line(src: &str, line: usize) -> Option<String> {
    let text = src.lines().nth(line.checked_sub(1)?)?;
    let (key, _) = text.split_once('=')?;
    let key = key.trim();
    if key.is_empty() || key.starts_with('#') {
        return None;
    }
    Some(qualify(src, line, key))
}

/// The 1-based line where the (qualified) `field` is assigned, or where its table starts.
fn line_of_field(src: &str, field: &str) -> Option<usize> {
    let mut table = String::new();
    let mut header_line = None;
    for (i, raw) in src.lines().enumerate() {
        let t = raw.trim();
        if let Some(h) = t.strip_prefix('[').and_then(|r| r.split(']').next()) {
            table = h.trim().to_string();
            if table == field {
                header_line = Some(i + 1);
            }
            continue;
        }
        if let Some((key, _)) = t.split_once('=') {
            let key = key.trim();
            let q = if table.is_empty() {
                key.to_string()
            } else {
                format!("{table}.{key}")
            };
            if q == field {
                return Some(i + 1);
            }
        }
    }
    header_line
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    const A: &str = r#"
name = "A"
width = 10
height = 10
cell_m = 20.0
speed_mps = 1.0
hours = 6.0
survivors = 15
detection_prob = 0.85
false_alarm_prob = 0.0
scan_requirement = 2
scan_range = 3
scan_s = 120.0
obstacle_ratio = 0.20
base = [0, 0]

[agents]
responder = 4
"#;

    fn err(src: &str) -> (usize, String, String) {
        match ScenarioFile::parse(src, "x.toml") {
            Err(ScenarioError::Invalid {
                line,
                field,
                reason,
                ..
            }) => (line, field, reason),
            other => panic!("expected an error, got {other:?}"),
        }
    }

    pub(crate) const GRID: &str = r#"
name = "g"
map = "grid"
width = 4
height = 3
hours = 2.0
survivors = 2
detection_prob = 0.8
scan_requirement = 1
scan_range = 1
base = [0, 0]
[agents]
responder = 1
[grid]
rows = ["..bw", "rdxw", "..ww"]
occupancy = [[0.0, 1.0, 2.0, 0.0], [0.0, 3.0, 4.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
"#;

    #[test]
    fn a_grid_map_is_its_cells_and_water_is_the_obstacle() {
        let s = ScenarioFile::parse(GRID, "g.toml")
            .unwrap()
            .resolve_seeded(1);
        let g = s.grid.as_ref().unwrap();
        assert_eq!(g.cells[2], Terrain::Building);
        assert_eq!(g.cells[5], Terrain::Damaged);
        assert_eq!(g.cells[6], Terrain::Rubble);
        assert_eq!(g.occupancy[6], 4.0);
        assert_eq!(s.obstacle_count(), 4);
        assert_eq!(s.free_cells(), 8);
        let water: Vec<bool> = g.cells.iter().map(|t| *t == Terrain::Water).collect();
        assert_eq!(g.blocked, water);
    }

    #[test]
    fn a_grid_that_does_not_fit_is_refused_by_name() {
        let cases = [
            (
                GRID.replace("map = \"grid\"\n", ""),
                "grid",
                "needs map = \"grid\"",
            ),
            (
                GRID.replace("\"..ww\"]", "\"..w\"]"),
                "grid.rows",
                "row 2 has 3 cells",
            ),
            (
                GRID.replace("\"rdxw\"", "\"rdqw\""),
                "grid.rows",
                "`q` is no class letter",
            ),
            (
                GRID.replace("\"..ww\"]", "]"),
                "grid.rows",
                "2 rows for a height of 3",
            ),
            (
                GRID.replace("4.0, 0.0]", "-4.0, 0.0]"),
                "grid.occupancy",
                "finite number >= 0",
            ),
            (
                GRID.replace("[0.0, 0.0, 0.0, 0.0]]", "]"),
                "grid.occupancy",
                "3 rows of 4",
            ),
            (
                GRID.replace("base = [0, 0]", "base = [3, 0]"),
                "base",
                "is water",
            ),
            (
                GRID.replace("width = 4", "width = [4, 5]"),
                "width",
                "fixed numbers",
            ),
        ];
        for (src, field, reason) in cases {
            let (_, f, r) = err(&src);
            assert_eq!(f, field, "{r}");
            assert!(r.contains(reason), "{r}");
        }
        let (_, f, _) = err(&A.replace("[agents]", "map = \"grid\"\n[agents]"));
        assert_eq!(f, "map");
    }

    #[test]
    fn parses_scenario_a() {
        let f = ScenarioFile::parse(A, "A.toml").unwrap();
        assert!(f.is_fixed());
        let s = f.resolve_seeded(1);
        assert_eq!(s.mission_ticks(), 1080);
        assert_eq!(s.scan_ticks(), 6);
        assert_eq!(s.tick_s(), 20.0);
        assert_eq!(s.agents, vec![AgentKind::Responder; 4]);
        assert_eq!(s.obstacle_count(), 20);
        assert!((s.prior() - 15.0 / 80.0).abs() < 1e-12);
    }

    #[test]
    fn unknown_field_is_named_with_its_line() {
        let src = A.replace("scan_s = 120.0", "scan_s = 120.0\nscan_speed = 3");
        let (line, field, reason) = err(&src);
        assert_eq!(field, "scan_speed");
        assert_eq!(line, 14);
        assert!(reason.contains("unknown field"), "{reason}");
    }

    #[test]
    fn unknown_field_in_a_table_is_qualified() {
        let src = format!("{A}medic = 2\n");
        let (line, field, _) = err(&src);
        assert_eq!(field, "agents.medic");
        assert_eq!(line, 19);
    }

    #[test]
    fn confirmation_keys_out_of_range_are_named() {
        for bad in ["0.5", "1.0", "0.3", "nan"] {
            let src = A.replace(
                "scan_s = 120.0",
                &format!("scan_s = 120.0\nconfirm_posterior = {bad}"),
            );
            let (_, field, reason) = err(&src);
            assert_eq!(field, "confirm_posterior", "{bad}");
            assert!(reason.contains("(0.5, 1)"), "{reason}");
        }
        let src = A.replace("scan_requirement = 2", "scan_requirement = 0");
        assert_eq!(err(&src).1, "scan_requirement");
        let ok = A.replace(
            "scan_s = 120.0",
            "scan_s = 120.0\nconfirm_posterior = 0.999",
        );
        let s = ScenarioFile::parse(&ok, "ok.toml")
            .unwrap()
            .resolve_seeded(1);
        assert_eq!(s.confirm_rule().posterior, 0.999);
        let default = ScenarioFile::parse(A, "a.toml").unwrap().resolve_seeded(1);
        assert_eq!(default.confirm_posterior, 0.995);
    }

    #[test]
    fn wrong_type_names_the_field() {
        let src = A.replace("survivors = 15", "survivors = \"many\"");
        let (line, field, _) = err(&src);
        assert_eq!((line, field.as_str()), (8, "survivors"));
    }

    #[test]
    fn out_of_range_value_names_field_and_line() {
        let src = A.replace("detection_prob = 0.85", "detection_prob = 1.5");
        let (line, field, reason) = err(&src);
        assert_eq!((line, field.as_str()), (9, "detection_prob"));
        assert!(reason.contains("must lie in"), "{reason}");
    }

    #[test]
    fn missing_field_is_named() {
        let src = A.replace("hours = 6.0\n", "");
        let (_, field, reason) = err(&src);
        assert_eq!(field, "hours");
        assert!(reason.contains("missing"), "{reason}");
    }

    #[test]
    fn inverted_range_and_bad_base_are_refused() {
        let (_, field, _) = err(&A.replace("width = 10", "width = [30, 20]"));
        assert_eq!(field, "width");
        let (line, field, _) = err(&A.replace("base = [0, 0]", "base = [10, 0]"));
        assert_eq!((line, field.as_str()), (15, "base"));
        let (_, field, _) = err(&A.replace("survivors = 15", "survivors = 95"));
        assert_eq!(field, "survivors");
        let (_, field, _) = err(&A.replace("responder = 4", "responder = 0"));
        assert_eq!(field, "agents");
    }

    #[test]
    fn not_toml_is_an_error_not_a_panic() {
        let (line, _, _) = err("name = \"A\"\nwidth = = 3\n");
        assert_eq!(line, 2);
        assert!(ScenarioFile::parse("", "e.toml").is_err());
        assert!(ScenarioFile::parse("\u{0}\u{1}garbage[[[", "g.toml").is_err());
    }

    #[test]
    fn ranges_are_drawn_within_bounds_and_deterministically() {
        let src = A
            .replace("width = 10", "width = [20, 40]")
            .replace("detection_prob = 0.85", "detection_prob = [0.6, 0.85]")
            .replace("responder = 4", "responder = [4, 8]");
        let f = ScenarioFile::parse(&src, "t.toml").unwrap();
        assert!(!f.is_fixed());
        for seed in 0..50 {
            let s = f.resolve_seeded(seed);
            assert!((20..=40).contains(&s.width));
            assert!((0.6..=0.85).contains(&s.detection_prob));
            assert!((4..=8).contains(&s.agents.len()));
            assert_eq!(s, f.resolve_seeded(seed));
        }
    }

    #[test]
    fn the_truth_table_is_accepted_and_dropped_unread() {
        let with_truth = format!(
            "{A}\n[truth]\ndetection_prob = 0.45\nfalse_alarm_prob = 0.04\n\n\
             [truth.placement]\nkind = \"rubble\"\nshare = 0.7\n"
        );
        let plain = ScenarioFile::parse(A, "A.toml").unwrap();
        let told = ScenarioFile::parse(&with_truth, "A.toml").unwrap();
        assert_eq!(told.truth, Some(TruthTable));
        // What the team resolves is the same scenario: nothing of the truth survives parsing.
        assert_eq!(told.resolve_seeded(3), plain.resolve_seeded(3));
        assert_eq!(
            format!("{:?}", told.resolve_seeded(3)),
            format!("{:?}", plain.resolve_seeded(3))
        );
    }

    #[test]
    fn map_kind_urban_shape_and_geo_parse_and_validate() {
        let src = format!(
            "map = \"urban\"\nbuilding_cells = [2, 5]\nstreet_cells = 2\n{A}\n\
             [geo]\norigin = [38.2682, 140.8694]\nrotation_deg = 12.5\n"
        );
        let s = ScenarioFile::parse(&src, "u.toml")
            .unwrap()
            .resolve_seeded(0);
        assert_eq!(s.map, MapKind::Urban);
        assert_eq!((s.building_cells, s.street_cells), ([2, 5], 2));
        let geo = s.geo.unwrap();
        assert_eq!((geo.origin, geo.rotation_deg), ([38.2682, 140.8694], 12.5));
        let plain = ScenarioFile::parse(A, "A.toml").unwrap().resolve_seeded(0);
        assert_eq!((plain.map, plain.geo), (MapKind::Scatter, None));
        let (line, field, _) = err(&format!("building_cells = [5, 2]\n{A}"));
        assert_eq!((line, field.as_str()), (1, "building_cells"));
        let (_, field, _) = err(&format!("{A}\n[geo]\norigin = [95.0, 0.0]\n"));
        assert_eq!(field, "geo.origin");
        let (_, field, _) = err(&format!("{A}\n[geo]\norigin = [1.0, 2.0]\nheight_m = 3\n"));
        assert_eq!(field, "geo.height_m");
        let (_, field, _) = err(&format!("map = \"maze\"\n{A}"));
        assert_eq!(field, "map");
    }

    #[test]
    fn kind_overrides_apply() {
        let src = format!("{A}drone = 1\n\n[kinds.drone]\ndetection_mult = 0.5\n");
        let s = ScenarioFile::parse(&src, "k.toml")
            .unwrap()
            .resolve_seeded(0);
        assert_eq!(s.agents.len(), 5);
        assert!((s.detection_prob_of(AgentKind::Drone) - 0.425).abs() < 1e-12);
        assert!(s.kind_params(AgentKind::Drone).flying);
        let (_, field, _) = err(&format!("{A}\n[kinds.drone]\ndetection_mult = 2.0\n"));
        assert_eq!(field, "kinds.drone.detection_mult");
    }
}
