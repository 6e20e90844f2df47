//! The GRBL backend (`grbl:PORT`) against the GRBL 1.1h emulator on a real pseudo-terminal:
//! the banner and alarm lock at power-up, `$H`, `G1 Z.. F..` moves in real time, the host's
//! soft limits, a hard limit's ALARM:1 and the unlock that follows, the safety door, and a move
//! that overruns its time stopped by feed hold and soft reset without losing the position.

use std::time::{Duration, Instant};
use threadgauge::driver::stage::axis::{move_time_s, AxisMechanics};
use threadgauge::driver::stage::grbl::GrblStage;
use threadgauge::driver::stage::grbl_emulator::{
    GrblEmulator, GrblEmulatorConfig, GrblSettings, GrblState,
};
use threadgauge::driver::stage::{AxisState, Stage, StageError};

const T: Duration = Duration::from_secs(20);

/// GRBL at 40 mm/s, 400 mm/s², homing seek 50 mm/s, the carriage 6 mm above the switch.
fn emulator(limit_high_mm: f64) -> GrblEmulator {
    GrblEmulator::start(GrblEmulatorConfig {
        settings: GrblSettings {
            max_rate_mm_min: 2400.0,
            accel_mm_s2: 400.0,
            homing_seek_mm_min: 3000.0,
            homing_feed_mm_min: 600.0,
            ..GrblSettings::default()
        },
        mechanics: AxisMechanics {
            start_mm: 6.0,
            limit_high_mm,
            encoder: false,
            ..AxisMechanics::default()
        },
        ..GrblEmulatorConfig::default()
    })
    .expect("start the GRBL emulator")
}

fn open(emu: &GrblEmulator) -> GrblStage {
    GrblStage::open(&emu.port_path().display().to_string()).expect("open grbl stage")
}

#[test]
fn homes_and_moves_with_the_documented_protocol() {
    let emu = emulator(305.0);
    let id = format!("grbl:{}", emu.port_path().display());
    let mut s = threadgauge::app::stages::registry()
        .open(&id)
        .expect("registry opens grbl");
    let info = s.info();
    assert_eq!(info.backend, "grbl");
    assert_eq!(info.firmware, "Grbl 1.1h ['$' for help]");
    assert!((info.mm_per_step - 1.0 / 320.0).abs() < 1e-12);
    // Power-up with homing enabled: the alarm lock.
    let st = s.status().unwrap();
    assert_eq!(st.state, AxisState::NotHomed);
    assert_eq!(st.position_mm, None);
    assert_eq!(st.soft_limits_mm, (0.0, 299.0));
    let e = s.move_to(5.0, T).unwrap_err();
    assert!(e.to_string().contains("not homed"), "{e}");
    let st = s.home(T).expect("$H");
    assert_eq!(st.state, AxisState::Idle);
    assert_eq!(st.position_mm, Some(0.0));
    assert_eq!(emu.state(), GrblState::Idle);
    // Pulled off 1 mm ($27) from the switch edge (less the backlash taken up reversing, and
    // what the seek ran past the edge in one step of the emulator's clock).
    let c0 = emu.carriage_mm();
    assert!((0.9..=1.0).contains(&c0), "carriage after homing {c0}");
    assert!(
        (emu.mpos_z() - (-300.0 + 1.0)).abs() < 1e-9,
        "MPos {}",
        emu.mpos_z()
    );
    let t0 = Instant::now();
    let st = s.move_to(25.0, T).expect("G1 Z");
    let took = t0.elapsed().as_secs_f64();
    let profile = move_time_s(25.0, 40.0, 400.0);
    assert!(
        took >= 0.95 * profile,
        "25 mm in {took:.3} s, profile {profile:.3} s"
    );
    assert_eq!(st.state, AxisState::Idle);
    assert!((st.position_mm.unwrap() - 25.0).abs() < 1e-6);
    assert!((emu.carriage_mm() - c0 - 25.0).abs() < 1e-6);
    // Soft limits are the host's: refused before anything is sent, no alarm.
    for bad in [299.5, -0.5] {
        let e = s.move_to(bad, T).unwrap_err();
        assert!(
            matches!(&e, StageError::Refused { reason, .. } if reason.contains("soft limits")),
            "{e}"
        );
    }
    assert!(emu.alarms().is_empty(), "{:?}", emu.alarms());
    assert_eq!(
        s.status().unwrap().position_mm.map(|p| p.round()),
        Some(25.0)
    );
}

#[test]
fn a_hard_limit_raises_alarm_1_and_needs_unlock_and_homing() {
    // The Z+ switch at 40 mm, well inside the 300 mm $132.
    let emu = emulator(40.0);
    let mut s = open(&emu);
    s.home(T).unwrap();
    let e = s.move_to(60.0, T).unwrap_err();
    match &e {
        StageError::Fault {
            state: AxisState::Limit { end },
            ..
        } => assert_eq!(end, "high"),
        other => panic!("expected a limit alarm, got {other}"),
    }
    assert_eq!(emu.alarms(), vec![1]);
    assert_eq!(emu.state(), GrblState::Alarm);
    let c = emu.carriage_mm();
    assert!((39.9..40.2).contains(&c), "stopped on the switch: {c}");
    let st = s.status().unwrap();
    assert_eq!(st.position_mm, None);
    let e = s.move_to(5.0, T).unwrap_err();
    assert!(e.to_string().contains("not homed"), "{e}");
    // Unlock: soft reset (the critical alarm waits for it) and $X; the position stays lost.
    let st = s.unlock().unwrap();
    assert_eq!(st.state, AxisState::NotHomed);
    assert_eq!(emu.state(), GrblState::Idle);
    assert!(
        s.move_to(5.0, T).is_err(),
        "moves need homing after a hard limit"
    );
    s.home(T).unwrap();
    assert_eq!(
        s.move_to(5.0, T).unwrap().position_mm.map(|p| p.round()),
        Some(5.0)
    );
}

#[test]
fn a_new_host_finds_the_critical_alarm_an_earlier_one_left() {
    let emu = GrblEmulator::start(GrblEmulatorConfig {
        reset_on_open: false,
        mechanics: AxisMechanics {
            start_mm: 4.0,
            limit_high_mm: 12.0,
            encoder: false,
            ..AxisMechanics::default()
        },
        settings: GrblSettings {
            homing_seek_mm_min: 3000.0,
            max_rate_mm_min: 2400.0,
            accel_mm_s2: 400.0,
            ..GrblSettings::default()
        },
        ..GrblEmulatorConfig::default()
    })
    .unwrap();
    let mut first = open(&emu);
    first.home(T).unwrap();
    assert!(first.move_to(20.0, T).is_err());
    drop(first);
    assert_eq!(emu.alarms(), vec![1]);
    // "[MSG:Reset to continue]": GRBL ignores lines; the new host resets it at open.
    let mut second = open(&emu);
    assert_eq!(second.status().unwrap().state, AxisState::NotHomed);
    second.home(T).unwrap();
    assert_eq!(
        second
            .move_to(5.0, T)
            .unwrap()
            .position_mm
            .map(|p| p.round()),
        Some(5.0)
    );
}

#[test]
fn the_safety_door_is_the_interlock() {
    let emu = emulator(305.0);
    let mut s = open(&emu);
    s.home(T).unwrap();
    emu.set_door_open(true);
    assert_eq!(s.status().unwrap().state, AxisState::Interlock);
    let e = s.move_to(5.0, T).unwrap_err();
    assert!(e.to_string().contains("door"), "{e}");
    let before = emu.carriage_mm();
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(emu.carriage_mm(), before);
    emu.set_door_open(false);
    assert_eq!(emu.state(), GrblState::Door(0));
    // Unlock resumes (cycle start); the position was never lost.
    let st = s.unlock().unwrap();
    assert_eq!(st.state, AxisState::Idle);
    assert_eq!(
        s.move_to(5.0, T).unwrap().position_mm.map(|p| p.round()),
        Some(5.0)
    );
}

#[test]
fn a_move_past_its_time_is_held_and_reset_keeping_the_position() {
    let emu = emulator(305.0);
    let mut s = open(&emu);
    s.home(T).unwrap();
    let e = s.move_to(200.0, Duration::from_millis(300)).unwrap_err();
    assert!(matches!(e, StageError::Timeout { .. }), "{e}");
    // Feed hold (`!`), Hold:0, then 0x18: no ALARM:3, GRBL idle, the position known.
    assert!(emu.alarms().is_empty(), "{:?}", emu.alarms());
    assert_eq!(emu.state(), GrblState::Idle);
    let st = s.status().unwrap();
    assert_eq!(st.state, AxisState::Idle);
    let p = st.position_mm.expect("still homed");
    assert!(p > 2.0 && p < 60.0, "stopped at {p}");
    let c = emu.carriage_mm();
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(emu.carriage_mm(), c, "the queued move was flushed");
    // The stage continues from there.
    assert_eq!(
        s.move_to(10.0, T).unwrap().position_mm.map(|p| p.round()),
        Some(10.0)
    );
}

#[test]
fn a_missing_port_is_named() {
    let e = GrblStage::open("/dev/no-such-grbl").unwrap_err();
    let m = e.to_string();
    assert!(
        m.contains("/dev/no-such-grbl") && m.contains("does not exist"),
        "{m}"
    );
    let e = threadgauge::app::stages::registry()
        .open("marlin:/dev/ttyUSB0")
        .err()
        .expect("an unknown prefix is refused");
    let m = e.to_string();
    assert!(
        m.contains("unknown stage") && m.contains("grbl") && m.contains("tgc"),
        "{m}"
    );
}

/// Starts a 5 s move of `s` (200 mm at 40 mm/s) and sets a stop request 0.3 s into it: the
/// move must end with `StageError::Stopped` within 2 s.
pub fn stop_mid_move(s: &mut dyn Stage) {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let setter = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(300));
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
        })
    };
    let t0 = Instant::now();
    let e = s.move_to_until(200.0, T, &stop).unwrap_err();
    let took = t0.elapsed();
    setter.join().unwrap();
    assert!(matches!(e, StageError::Stopped { .. }), "{e}");
    assert!(took < Duration::from_secs(2), "stopped after {took:?}");
}

#[test]
fn a_stop_request_holds_a_move_and_keeps_the_position() {
    let emu = emulator(305.0);
    let mut s = open(&emu);
    s.home(T).unwrap();
    stop_mid_move(&mut s);
    assert!(emu.alarms().is_empty(), "{:?}", emu.alarms());
    let st = s.status().unwrap();
    assert_eq!(st.state, AxisState::Idle);
    let p = st.position_mm.expect("still homed");
    assert!(p > 2.0 && p < 60.0, "stopped at {p}");
    let c = emu.carriage_mm();
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(emu.carriage_mm(), c, "the move was flushed, not resumed");
}
