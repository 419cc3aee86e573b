//! The recovery policy driven by tokio's paused clock against a scripted [`SourceControl`]:
//! every run is the same, to the millisecond.

use std::collections::{HashMap, VecDeque};
use std::sync::Mutex;

use tokio::time::{Instant, sleep};

use super::*;

/// What the fake does with the next restart.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Outcome {
    /// Applied; the source is healthy at once.
    Takes,
    /// Applied, but the source stays silent (the other end not ready yet).
    DoesNotTake,
    /// The first update is refused.
    Refused,
    /// The sources were removed, the second update failed.
    LeavesWithout,
    /// No answer (the hub went away mid-call).
    Unreachable,
}

#[derive(Default)]
struct FakeState {
    streams: HashMap<(Place, String), Vec<ObservedSource>>,
    script: VecDeque<Outcome>,
    /// (time since the start, call)
    calls: Vec<(Duration, String)>,
}

/// A scripted [`SourceControl`]: streams with sources that are healthy or silent, restarts
/// that go as scripted (then take).
struct Fake {
    start: Instant,
    state: Mutex<FakeState>,
}

const HEALTHY: Option<Duration> = Some(Duration::from_millis(200));

impl Fake {
    fn new() -> Self {
        Self {
            start: Instant::now(),
            state: Mutex::default(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, FakeState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn script(&self, outcomes: &[Outcome]) {
        self.lock().script.extend(outcomes);
    }

    /// Sets a source's activity (`None`: silent), adding it if missing.
    fn set(&self, place: Place, stream: &str, source: &str, active: Option<Duration>) {
        let mut st = self.lock();
        let list = st.streams.entry((place, stream.to_owned())).or_default();
        match list.iter_mut().find(|s| s.name == source) {
            Some(s) => s.active = active,
            None => list.push(ObservedSource {
                name: source.to_owned(),
                active,
            }),
        }
    }

    fn remove(&self, place: Place, stream: &str, source: &str) {
        let mut st = self.lock();
        if let Some(list) = st.streams.get_mut(&(place, stream.to_owned())) {
            list.retain(|s| s.name != source);
        }
    }

    fn call(&self, what: String) {
        let at = self.start.elapsed();
        self.lock().calls.push((at, what));
    }

    fn calls(&self) -> Vec<(Duration, String)> {
        self.lock().calls.clone()
    }

    /// The times of the calls, in whole seconds since the start.
    fn call_secs(&self) -> Vec<u64> {
        self.calls().iter().map(|(t, _)| t.as_secs()).collect()
    }
}

impl SourceControl for Fake {
    async fn sources(
        &self,
        place: Place,
        stream: &str,
    ) -> Result<Vec<ObservedSource>, ControlError> {
        self.lock()
            .streams
            .get(&(place, stream.to_owned()))
            .cloned()
            .ok_or_else(|| ControlError::NotFound(stream.to_owned()))
    }

    async fn restart(
        &self,
        place: Place,
        stream: &str,
        which: Which<'_>,
    ) -> Result<(), ControlError> {
        self.call(format!("restart {stream}"));
        let mut st = self.lock();
        let outcome = st.script.pop_front().unwrap_or(Outcome::Takes);
        let list = st
            .streams
            .get_mut(&(place, stream.to_owned()))
            .ok_or_else(|| ControlError::NotFound(stream.to_owned()))?;
        match outcome {
            Outcome::Unreachable => Err(ControlError::Unreachable(stream.to_owned())),
            Outcome::Refused => Err(ControlError::Update {
                stream: stream.to_owned(),
                error: "scripted".into(),
            }),
            Outcome::LeavesWithout => {
                list.retain(|s| !which.picks(&s.name));
                Err(ControlError::LeftWithout(stream.to_owned()))
            }
            Outcome::Takes | Outcome::DoesNotTake => {
                for s in list.iter_mut().filter(|s| which.picks(&s.name)) {
                    s.active = if outcome == Outcome::Takes {
                        HEALTHY
                    } else {
                        None
                    };
                }
                Ok(())
            }
        }
    }

    async fn add(&self, place: Place, stream: &str, source: &Wanted) -> Result<(), ControlError> {
        self.call(format!("add {stream}"));
        self.set(place, stream, &source.name, HEALTHY);
        Ok(())
    }
}

fn view() -> Watched {
    Watched {
        place: Place::Leaf,
        stream: "VIEW_t1".into(),
        wanted: vec![Wanted {
            name: "REGION".into(),
            domain: "hub".into(),
        }],
    }
}

fn view_key() -> SourceKey {
    SourceKey {
        place: Place::Leaf,
        stream: "VIEW_t1".into(),
        source: "REGION".into(),
    }
}

/// A watchdog, the fake with a healthy `VIEW_t1 <- REGION`, and the counters.
fn setup() -> (Watchdog, Fake, RecoveryCounters) {
    let fake = Fake::new();
    fake.set(Place::Leaf, "VIEW_t1", "REGION", HEALTHY);
    (
        Watchdog::new(PolicyConfig::default(), 7),
        fake,
        RecoveryCounters::default(),
    )
}

/// Checks once a second (as the teams task does) for `secs` seconds; `link(t)` says whether
/// the hub answers at second `t` since the fake's start.
async fn run(
    wd: &mut Watchdog,
    fake: &Fake,
    counters: &RecoveryCounters,
    secs: u64,
    link: impl Fn(u64) -> bool,
) {
    for _ in 0..secs {
        sleep(Duration::from_secs(1)).await;
        let t = fake.start.elapsed().as_secs();
        let obs = wd.observe(fake, &[view()]).await;
        wd.act(fake, &obs, link(t), Instant::now(), counters).await;
    }
}

fn up(_: u64) -> bool {
    true
}

#[test]
fn backoff_doubles_to_the_cap_with_seeded_jitter() {
    let p = Policy::new(PolicyConfig::default(), 7);
    let key = view_key();
    let secs: Vec<f64> = (0..8).map(|f| p.backoff(&key, f).as_secs_f64()).collect();
    for (f, &s) in secs.iter().enumerate() {
        let plain = (2.0 * f64::from(1u32 << f)).min(16.0);
        assert!(
            s >= plain && s <= (plain * 1.2).min(16.0),
            "{f}: {s} against {plain}"
        );
    }
    assert_eq!(secs[7], 16.0, "capped");
    // The same seed gives the same waits; another seed others.
    let again = Policy::new(PolicyConfig::default(), 7);
    assert_eq!(p.backoff(&key, 1), again.backoff(&key, 1));
    let other = Policy::new(PolicyConfig::default(), 8);
    assert_ne!(p.backoff(&key, 1), other.backoff(&key, 1));
}

#[tokio::test(start_paused = true)]
async fn a_healthy_source_is_left_alone() {
    let (mut wd, fake, counters) = setup();
    run(&mut wd, &fake, &counters, 60, up).await;
    assert!(fake.calls().is_empty());
    assert_eq!(counters.values(), CounterValues::default());
}

#[tokio::test(start_paused = true)]
async fn a_restart_that_fails_backs_off_then_recovers() {
    let (mut wd, fake, counters) = setup();
    run(&mut wd, &fake, &counters, 5, up).await;
    // The hub restarted: silent from second 5 on. The first restart does not take, the
    // second is refused, the third takes.
    fake.set(Place::Leaf, "VIEW_t1", "REGION", None);
    fake.script(&[Outcome::DoesNotTake, Outcome::Refused, Outcome::Takes]);
    run(&mut wd, &fake, &counters, 30, up).await;
    let p = wd.policy();
    let key = view_key();
    let (w0, w1, w2) = (p.backoff(&key, 0), p.backoff(&key, 1), p.backoff(&key, 2));
    // At once on the first silent look, then after each wait (looks are whole seconds).
    let t1 = 6;
    let t2 = t1 + w0.as_secs() + 1;
    let t3 = t2 + w2.as_secs() + 1;
    assert_eq!(fake.call_secs(), vec![t1, t2, t3], "{:?}", fake.calls());
    assert!(w0 < w1 && w1 < w2, "the wait doubles: {w0:?} {w1:?} {w2:?}");
    let v = counters.values();
    assert_eq!(
        v.restarts_applied, 2,
        "the refused restart is not counted: {v:?}"
    );
    assert_eq!(
        v.restarts_failed, 2,
        "one did not take, one was refused: {v:?}"
    );
    assert_eq!(v.restarts_confirmed, 1, "{v:?}");
    assert_eq!(v.restarts_held_back, (t2 - t1 - 1) + (t3 - t2 - 1), "{v:?}");
    assert_eq!(v.sources_recreated, 0);
}

#[tokio::test(start_paused = true)]
async fn a_recovered_source_starts_from_the_base_wait() {
    let (mut wd, fake, counters) = setup();
    run(&mut wd, &fake, &counters, 5, up).await;
    fake.set(Place::Leaf, "VIEW_t1", "REGION", None);
    fake.script(&[Outcome::DoesNotTake, Outcome::DoesNotTake, Outcome::Takes]);
    run(&mut wd, &fake, &counters, 30, up).await;
    assert_eq!(
        wd.policy().failures(&view_key()),
        0,
        "healthy for 10 s: forgotten"
    );
    assert!(!wd.policy().recovering());
    let before = fake.calls().len();
    // Silent again: restarted at the next look, and one that does not take is tried again
    // after the base wait, not the escalated one.
    fake.set(Place::Leaf, "VIEW_t1", "REGION", None);
    fake.script(&[Outcome::DoesNotTake]);
    let t0 = fake.start.elapsed().as_secs();
    run(&mut wd, &fake, &counters, 10, up).await;
    let base = wd.policy().backoff(&view_key(), 0).as_secs();
    assert_eq!(
        fake.call_secs()[before..],
        [t0 + 1, t0 + 1 + base + 1],
        "{:?}",
        fake.calls()
    );
}

#[tokio::test(start_paused = true)]
async fn a_source_healthy_only_briefly_keeps_its_failures() {
    let (mut wd, fake, counters) = setup();
    fake.set(Place::Leaf, "VIEW_t1", "REGION", None);
    fake.script(&[Outcome::DoesNotTake, Outcome::DoesNotTake, Outcome::Takes]);
    // Restarts at 4, 7 and 12 s; healthy from 13 s.
    run(&mut wd, &fake, &counters, 16, up).await;
    assert_eq!(
        wd.policy().failures(&view_key()),
        2,
        "healthy for less than 10 s"
    );
    run(&mut wd, &fake, &counters, 8, up).await;
    assert_eq!(wd.policy().failures(&view_key()), 0);
}

#[tokio::test(start_paused = true)]
async fn a_return_of_the_hub_starts_a_new_incident() {
    let (mut wd, fake, counters) = setup();
    fake.set(Place::Leaf, "VIEW_t1", "REGION", None);
    // Escalated: four restarts that did not take.
    fake.script(&[Outcome::DoesNotTake; 4]);
    run(&mut wd, &fake, &counters, 28, up).await;
    assert_eq!(fake.calls().len(), 4, "{:?}", fake.calls());
    assert!(wd.policy().failures(&view_key()) >= 3);
    // The hub comes back: restarted at once though the back-off has not run out, and a
    // restart that does not take waits the base wait only.
    fake.script(&[Outcome::DoesNotTake]);
    let t0 = fake.start.elapsed().as_secs();
    wd.hub_back(&fake, &[view()], &[], Instant::now(), &counters)
        .await;
    assert_eq!(wd.policy().failures(&view_key()), 0);
    run(&mut wd, &fake, &counters, 5, up).await;
    let base = wd.policy().backoff(&view_key(), 0).as_secs();
    assert_eq!(
        fake.call_secs()[4..],
        [t0, t0 + base + 1],
        "{:?}",
        fake.calls()
    );
    assert_eq!(counters.values().incidents, 1);
    assert_eq!(
        fake.lock().streams[&(Place::Leaf, "VIEW_t1".into())][0].active,
        HEALTHY
    );
}

#[tokio::test(start_paused = true)]
async fn a_source_left_out_is_added_back() {
    let (mut wd, fake, counters) = setup();
    run(&mut wd, &fake, &counters, 3, up).await;
    // A restart whose second update failed leaves the stream without its source.
    fake.set(Place::Leaf, "VIEW_t1", "REGION", None);
    fake.script(&[Outcome::LeavesWithout]);
    run(&mut wd, &fake, &counters, 10, up).await;
    let calls: Vec<String> = fake.calls().into_iter().map(|(_, c)| c).collect();
    assert_eq!(calls, ["restart VIEW_t1", "add VIEW_t1"]);
    let v = counters.values();
    assert_eq!(
        (v.restarts_applied, v.restarts_failed, v.sources_recreated),
        (0, 1, 1)
    );
    assert_eq!(v.restarts_confirmed, 1, "the re-added source is healthy");
    // Removed by someone else: added back at the next look (the back-off ran out).
    fake.remove(Place::Leaf, "VIEW_t1", "REGION");
    run(&mut wd, &fake, &counters, 1, up).await;
    assert_eq!(fake.calls().len(), 3);
    assert_eq!(counters.values().sources_recreated, 2);
}

#[tokio::test(start_paused = true)]
async fn nothing_is_restarted_into_a_cut_link() {
    let (mut wd, fake, counters) = setup();
    run(&mut wd, &fake, &counters, 3, up).await;
    // The link is cut from second 4 to 40: the source is silent, nothing is tried and nothing
    // escalates; once the hub answers it is restarted at once.
    fake.set(Place::Leaf, "VIEW_t1", "REGION", None);
    run(&mut wd, &fake, &counters, 40, |t| !(4..=40).contains(&t)).await;
    assert_eq!(fake.call_secs(), [41], "{:?}", fake.calls());
    assert_eq!(wd.policy().failures(&view_key()), 0);
    let v = counters.values();
    assert_eq!((v.restarts_applied, v.restarts_held_back), (1, 0), "{v:?}");
}

#[tokio::test(start_paused = true)]
async fn a_new_source_gets_a_grace_period() {
    let (mut wd, fake, counters) = setup();
    fake.set(Place::Leaf, "VIEW_t1", "REGION", None);
    run(&mut wd, &fake, &counters, 10, up).await;
    // First looked at, silent, at second 1: left to the server for the grace.
    let grace = PolicyConfig::default().grace.as_secs();
    assert_eq!(fake.call_secs(), [1 + grace], "{:?}", fake.calls());
}

#[tokio::test(start_paused = true)]
async fn hub_back_restarts_every_source_of_the_shared_streams() {
    let counters = RecoveryCounters::default();
    let mut wd = Watchdog::new(PolicyConfig::default(), 1);
    let fake = Fake::new();
    fake.set(Place::Hub, "REGION", "MAP_t1", None);
    fake.set(Place::Hub, "REGION", "MAP_t2", None);
    let region = Watched {
        place: Place::Hub,
        stream: "REGION".into(),
        wanted: vec![Wanted {
            name: "MAP_t1".into(),
            domain: "t1".into(),
        }],
    };
    wd.hub_back(
        &fake,
        std::slice::from_ref(&region),
        &[(Place::Hub, "REGION".into())],
        Instant::now(),
        &counters,
    )
    .await;
    let st = fake.lock();
    assert!(
        st.streams[&(Place::Hub, "REGION".into())]
            .iter()
            .all(|s| s.active == HEALTHY)
    );
    assert_eq!(counters.values().restarts_applied, 1);
}

#[tokio::test(start_paused = true)]
async fn a_stream_not_created_yet_is_no_failed_recovery() {
    let (mut wd, fake, counters) = setup();
    let missing = Watched {
        place: Place::Hub,
        stream: "OBJ_models_t1".into(),
        wanted: vec![Wanted {
            name: "OBJ_models_t1".into(),
            domain: "t1".into(),
        }],
    };
    wd.hub_back(&fake, &[view(), missing], &[], Instant::now(), &counters)
        .await;
    run(&mut wd, &fake, &counters, 3, up).await;
    // Else the task would look at the hub every second for the rest of the session.
    assert!(!wd.policy().recovering());
    let v = counters.values();
    assert_eq!((v.restarts_applied, v.restarts_failed), (1, 0), "{v:?}");
}

#[tokio::test(start_paused = true)]
async fn a_hub_that_stops_answering_ends_the_pass_without_a_failure() {
    let (mut wd, fake, counters) = setup();
    // VIEW seen healthy first: no grace later.
    run(&mut wd, &fake, &counters, 1, up).await;
    fake.set(Place::Hub, "REGION", "MAP_t1", None);
    let region = Watched {
        place: Place::Hub,
        stream: "REGION".into(),
        wanted: vec![Wanted {
            name: "MAP_t1".into(),
            domain: "t1".into(),
        }],
    };
    // The hub goes away during a hub-back restart: the rest is not tried (each call would
    // wait for its timeout), and nothing escalates.
    fake.script(&[Outcome::Unreachable]);
    let answered = wd
        .hub_back(&fake, &[region, view()], &[], Instant::now(), &counters)
        .await;
    assert!(!answered);
    assert_eq!(fake.calls().len(), 1, "{:?}", fake.calls());
    // Likewise in a check: the first call finds no answer, the rest count as link down.
    sleep(Duration::from_secs(5)).await;
    fake.set(Place::Leaf, "VIEW_t1", "REGION", None);
    fake.script(&[Outcome::Unreachable]);
    let mut obs = wd.observe(&fake, &[view()]).await;
    obs.extend(obs.clone());
    let pass = wd.act(&fake, &obs, true, Instant::now(), &counters).await;
    assert!(pass.unreachable);
    assert_eq!(pass.decided[1].1, Decision::LinkDown);
    assert_eq!(fake.calls().len(), 2);
    assert_eq!(wd.policy().failures(&view_key()), 0);
    let v = counters.values();
    assert_eq!((v.restarts_applied, v.restarts_failed), (0, 0), "{v:?}");
    // The hub answers again: restarted at the next look, no back-off owed.
    run(&mut wd, &fake, &counters, 1, up).await;
    assert_eq!(fake.calls().len(), 3);
    assert_eq!(counters.values().restarts_applied, 1);
}
