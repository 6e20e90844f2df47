//! The heartbeat follows the controller's watchdog, and a noisy link neither trips the laser
//! spuriously nor leaves the host believing a wrong state (emulators on real ptys, in this
//! process; the 100-run figures are in `cargo bench --bench laser_link`).

use std::time::{Duration, Instant};
use threadgauge::driver::laser::protocol::Reason;
use threadgauge::driver::laser::{
    Emulator, EmulatorConfig, EmulatorEvent, LaserConfig, LaserController, PortTarget,
};

fn emulator(corrupt: f64, watchdog_ms: u16, seed: u64) -> Emulator {
    Emulator::start(EmulatorConfig {
        corrupt_rate: corrupt,
        watchdog_ms,
        seed,
        ..EmulatorConfig::default()
    })
    .expect("emulator")
}

fn open(emu: &Emulator) -> LaserController {
    LaserController::open_with(
        PortTarget::Path(emu.port_path()),
        LaserConfig {
            banner_timeout: Duration::from_millis(1000),
            ..LaserConfig::default()
        },
    )
    .expect("controller opens")
}

/// Watchdog trips the emulator recorded.
fn watchdog_trips(emu: &Emulator) -> usize {
    emu.events()
        .try_iter()
        .filter(|e| {
            matches!(
                e,
                EmulatorEvent::Laser {
                    on: false,
                    reason: Reason::Watchdog,
                    ..
                }
            )
        })
        .count()
}

/// What one held session saw.
struct Held {
    /// Trips the host reported (each with its cause), as (budget exceeded, cause).
    host_trips: Vec<(bool, String)>,
    /// Trips the emulator recorded.
    emulator_trips: usize,
    /// Checks where the host's belief and the emulator's laser differed for more than the
    /// time the host needs to learn a change (one heartbeat round plus a margin).
    wrong_state: usize,
    answer_rate: f64,
    heartbeat_period_ms: f64,
}

/// Holds the laser on for `secs` (switching it on again after a trip, as an operator would),
/// comparing the host's belief with the emulator's truth every 20 ms.
fn hold(corrupt: f64, watchdog_ms: u16, seed: u64, secs: f64) -> Held {
    let emu = emulator(corrupt, watchdog_ms, seed);
    let laser = open(&emu);
    while laser.on().is_err() {}
    let t0 = Instant::now();
    let mut host_trips = Vec::new();
    let mut wrong_since: Option<Instant> = None;
    let mut wrong_state = 0;
    let learn = Duration::from_millis(u64::from(watchdog_ms) + 200);
    while t0.elapsed().as_secs_f64() < secs {
        std::thread::sleep(Duration::from_millis(20));
        for t in laser.take_trips() {
            host_trips.push((t.budget_exceeded, t.cause));
            // The host learnt it: on again (a retried ON after a trip is allowed, §4).
            let _ = laser.on();
        }
        if laser.believed_on() != emu.laser_on() {
            let since = *wrong_since.get_or_insert_with(Instant::now);
            if since.elapsed() > learn {
                wrong_state += 1;
                wrong_since = None;
            }
        } else {
            wrong_since = None;
        }
    }
    let q = laser.link_quality();
    while laser.off().is_err() {}
    drop(laser);
    Held {
        host_trips,
        emulator_trips: watchdog_trips(&emu),
        wrong_state,
        answer_rate: q.answer_rate,
        heartbeat_period_ms: q.heartbeat_period_ms,
    }
}

#[test]
fn the_heartbeat_period_follows_the_reported_watchdog() {
    let h = hold(0.0, 100, 1, 1.0);
    assert_eq!(h.heartbeat_period_ms, 20.0, "watchdog 100 ms: every 20 ms");
    assert_eq!(h.emulator_trips, 0, "{:?}", h.host_trips);
    assert!(h.host_trips.is_empty());
    assert_eq!(h.wrong_state, 0);
    // A clean link: attempts go unanswered only when a reply is later than the 20 ms attempt
    // timeout (a loaded machine), and are then retried.
    assert!(h.answer_rate > 0.5, "answered {:.2}", h.answer_rate);
    let d = hold(0.0, 500, 2, 0.5);
    assert_eq!(
        d.heartbeat_period_ms, 100.0,
        "watchdog 500 ms: every 100 ms"
    );
}

#[test]
fn one_percent_corruption_never_trips_the_laser() {
    let runs: Vec<Held> = std::thread::scope(|s| {
        let hs: Vec<_> = (1..=4)
            .map(|seed| s.spawn(move || hold(0.01, 500, seed, 3.0)))
            .collect();
        hs.into_iter().map(|h| h.join().expect("a run")).collect()
    });
    for (i, r) in runs.iter().enumerate() {
        println!(
            "1 %: run {i}: answered {:.1} %, host trips {:?}, emulator trips {}",
            100.0 * r.answer_rate,
            r.host_trips,
            r.emulator_trips
        );
        assert_eq!(r.emulator_trips, 0, "run {i}: {:?}", r.host_trips);
        assert!(r.host_trips.is_empty(), "run {i}: {:?}", r.host_trips);
        assert_eq!(r.wrong_state, 0, "run {i}");
        assert!(
            r.answer_rate < 1.0 && r.answer_rate > 0.6,
            "run {i}: corruption seen"
        );
    }
}

#[test]
fn five_percent_corruption_trips_only_past_the_budget_and_says_why() {
    let runs: Vec<Held> = std::thread::scope(|s| {
        let hs: Vec<_> = (11..=14)
            .map(|seed| s.spawn(move || hold(0.05, 500, seed, 3.0)))
            .collect();
        hs.into_iter().map(|h| h.join().expect("a run")).collect()
    });
    for (i, r) in runs.iter().enumerate() {
        println!(
            "5 %: run {i}: answered {:.1} %, host trips {:?}, emulator trips {}",
            100.0 * r.answer_rate,
            r.host_trips,
            r.emulator_trips
        );
        // Every trip the controller made, the host reported, and each was a real one.
        assert_eq!(r.host_trips.len(), r.emulator_trips, "run {i}");
        for (exceeded, cause) in &r.host_trips {
            assert!(exceeded, "run {i}: a spurious trip: {cause}");
            assert!(cause.starts_with("watchdog:"), "{cause}");
        }
        assert_eq!(r.wrong_state, 0, "run {i}");
    }
}
