//! The controller board's axis (`tgc:PORT`, hw/PROTOCOL.md §11) through the host driver against
//! the emulator on a real pseudo-terminal: homing, moves in real time, soft-limit refusal, hard
//! limit stop, interlock refusal and stop, the watchdog stop, missed steps caught by the encoder,
//! and the laser and the axis sharing one link.

use std::io::{Read, Write};
use std::sync::Arc;
use std::time::{Duration, Instant};
use threadgauge::driver::laser::emulator::{Emulator, EmulatorConfig, EmulatorEvent};
use threadgauge::driver::laser::protocol::{AxisConfig, AxisFault, FrameDecoder, Request};
use threadgauge::driver::laser::LaserController;
use threadgauge::driver::stage::axis::{move_time_s, AxisMechanics};
use threadgauge::driver::stage::tgc::TgcStage;
use threadgauge::driver::stage::{AxisState, Stage, StageError};

const T: Duration = Duration::from_secs(20);

fn emulator(mech: AxisMechanics) -> Emulator {
    Emulator::start(EmulatorConfig {
        axis: Some(mech),
        ..EmulatorConfig::default()
    })
    .expect("start the emulator")
}

fn mech() -> AxisMechanics {
    AxisMechanics {
        start_mm: 6.0,
        ..AxisMechanics::default()
    }
}

/// A brisk configuration: 40 mm/s, 400 mm/s², homing at 20 mm/s, soft limits 0..`max_mm`.
fn fast(max_mm: f64) -> AxisConfig {
    AxisConfig {
        soft_max_steps: (max_mm / 0.003_125).round() as i32,
        speed_sps: 12_800,
        accel_sps2: 128_000,
        home_speed_sps: 6_400,
        ..AxisConfig::reference()
    }
}

fn open(emu: &Emulator, max_mm: f64) -> TgcStage {
    let mut s = TgcStage::open(&emu.port_path().display().to_string()).expect("open tgc stage");
    s.set_config(fast(max_mm)).expect("AXIS CONFIG");
    s
}

#[test]
fn homes_moves_in_real_time_and_shows_the_backlash() {
    let emu = emulator(mech());
    // Through the application's registry, as `threadgauge stage` opens it.
    let id = format!("tgc:{}", emu.port_path().display());
    let mut reg_stage = threadgauge::app::stages::registry()
        .open(&id)
        .expect("registry opens tgc");
    assert_eq!(reg_stage.info().backend, "tgc");
    assert!((reg_stage.info().mm_per_step - 0.003_125).abs() < 1e-12);
    let st = reg_stage.status().unwrap();
    assert_eq!(st.state, AxisState::NotHomed);
    assert_eq!(st.position_mm, None);
    drop(reg_stage);

    let mut s = open(&emu, 300.0);
    let e = s.move_to(5.0, T).unwrap_err();
    assert!(
        matches!(&e, StageError::Refused { reason, .. } if reason.contains("not homed")),
        "{e}"
    );
    let st = s.home(T).expect("home");
    assert_eq!(st.state, AxisState::Idle);
    assert_eq!(st.position_mm, Some(0.0));
    // Homed moving down onto the switch, the carriage then sits the backlash below the counted
    // zero when pushed from below: a constant offset, within a few steps of it.
    let truth = emu.axis_carriage_mm().unwrap();
    assert!(
        (-0.031 - 0.006..=0.001).contains(&truth),
        "carriage at {truth} mm after homing"
    );
    s.move_to(10.0, T).unwrap();
    let up10 = emu.axis_carriage_mm().unwrap();

    // 20 mm at 40 mm/s and 400 mm/s²: 0.6 s, longer than the 500 ms watchdog (the heartbeat
    // keeps it going), and no shorter than the profile allows.
    let t0 = Instant::now();
    let st = s.move_to(30.0, T).expect("move to 30");
    let took = t0.elapsed().as_secs_f64();
    let profile = move_time_s(20.0, 40.0, 400.0);
    assert!(
        took >= 0.95 * profile,
        "moved 20 mm in {took:.3} s, profile {profile:.3} s"
    );
    assert_eq!(st.state, AxisState::Idle);
    assert!((st.position_mm.unwrap() - 30.0).abs() < 1e-9);
    let up30 = emu.axis_carriage_mm().unwrap();
    assert!(
        (up30 - up10 - 20.0).abs() < 1e-6,
        "20 mm from below: {}",
        up30 - up10
    );
    // Back down to 10: the carriage lags by the 30 um backlash.
    s.move_to(10.0, T).unwrap();
    let down10 = emu.axis_carriage_mm().unwrap();
    assert!(
        (down10 - up10 - 0.030).abs() < 1e-6,
        "backlash seen: {} mm",
        down10 - up10
    );
    let r = s.axis_report().unwrap();
    assert_eq!(r.position_steps, 3200);
    assert_eq!(r.encoder_steps, 3200, "the encoder does not see backlash");
}

#[test]
fn soft_limits_refuse_and_a_hard_limit_stops_and_loses_the_position() {
    let emu = emulator(AxisMechanics {
        limit_high_mm: 20.0,
        ..mech()
    });
    // The technician's soft limit lies beyond the high switch at 20 mm.
    let mut s = open(&emu, 30.0);
    s.home(T).unwrap();
    for bad in [30.5, -0.5] {
        let e = s.move_to(bad, T).unwrap_err();
        assert!(
            matches!(&e, StageError::Refused { reason, .. } if reason.contains("soft limits")),
            "{e}"
        );
    }
    assert_eq!(
        s.status().unwrap().position_mm,
        Some(0.0),
        "a refused move does not move"
    );
    let e = s.move_to(25.0, T).unwrap_err();
    match &e {
        StageError::Fault {
            state: AxisState::Limit { end },
            ..
        } => assert_eq!(end, "high"),
        other => panic!("expected a limit fault, got {other}"),
    }
    let c = emu.axis_carriage_mm().unwrap();
    assert!(
        (19.9..20.1).contains(&c),
        "stopped at once on the switch: {c}"
    );
    let st = s.status().unwrap();
    assert_eq!(st.position_mm, None, "the position is lost");
    assert_eq!(st.state, AxisState::Limit { end: "high".into() });
    let ev = s.controller().last_axis_event().expect("AXIS EVENT");
    assert_eq!(ev.fault, AxisFault::LimitHigh);
    let e = s.move_to(5.0, T).unwrap_err();
    assert!(e.to_string().contains("not homed"), "{e}");
    // Homing recovers.
    s.home(T).unwrap();
    assert_eq!(s.move_to(5.0, T).unwrap().position_mm, Some(5.0));
}

#[test]
fn the_axis_does_not_move_with_the_interlock_open_and_stops_when_it_opens() {
    let emu = emulator(mech());
    let mut s = open(&emu, 300.0);
    emu.set_interlock_open(true);
    let e = s.home(T).unwrap_err();
    assert!(
        matches!(
            &e,
            StageError::Fault {
                state: AxisState::Interlock,
                ..
            }
        ),
        "{e}"
    );
    let before = emu.axis_carriage_mm().unwrap();
    emu.set_interlock_open(false);
    s.home(T).unwrap();
    assert!(before > 5.9, "it did not move while the interlock was open");
    emu.set_interlock_open(true);
    let e = s.move_to(5.0, T).unwrap_err();
    assert!(e.to_string().contains("interlock"), "{e}");
    assert_eq!(s.status().unwrap().state, AxisState::Interlock);
    emu.set_interlock_open(false);
    // Opening during a move: the axis stops at once and the position is lost.
    s.controller().axis_move(64_000).unwrap(); // 200 mm, seconds away
    std::thread::sleep(Duration::from_millis(150));
    emu.set_interlock_open(true);
    let stopped_at = emu.axis_carriage_mm().unwrap();
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(
        emu.axis_carriage_mm().unwrap(),
        stopped_at,
        "it kept moving"
    );
    assert!(stopped_at > 0.5 && stopped_at < 100.0, "{stopped_at}");
    let st = s.status().unwrap();
    assert_eq!(st.state, AxisState::Interlock);
    assert_eq!(st.position_mm, None);
    assert_eq!(
        s.controller().last_axis_event().map(|e| e.fault),
        Some(AxisFault::Interlock)
    );
}

#[test]
fn the_watchdog_stops_the_axis_of_a_silent_host() {
    let emu = emulator(AxisMechanics {
        start_mm: 40.0,
        ..AxisMechanics::default()
    });
    let mut port = serialport::new(emu.port_path().to_string_lossy(), 115_200)
        .timeout(Duration::from_millis(50))
        .open()
        .expect("open the pty");
    std::thread::sleep(Duration::from_millis(200)); // the banner
    let mut junk = [0u8; 256];
    let _ = port.read(&mut junk);
    // AXIS HOME (8 s from 40 mm at 5 mm/s), then silence.
    port.write_all(&Request::AxisHome.to_frame(1).encode())
        .unwrap();
    let t0 = Instant::now();
    let mut dec = FrameDecoder::new();
    let mut event = None;
    while t0.elapsed() < Duration::from_secs(3) && event.is_none() {
        let mut buf = [0u8; 256];
        if let Ok(n) = port.read(&mut buf) {
            for f in dec.feed(&buf[..n]).into_iter().flatten() {
                if f.kind == 0xC1 {
                    event = Some((t0.elapsed(), f));
                }
            }
        }
    }
    let (after, f) = event.expect("an AXIS EVENT");
    assert_eq!(f.data[0], AxisFault::Watchdog.code());
    assert!(
        after >= Duration::from_millis(500),
        "stopped after {after:?}"
    );
    let r = emu.axis_report().unwrap();
    assert_eq!(r.fault, AxisFault::Watchdog);
    assert!(!r.homed());
    let c = emu.axis_carriage_mm().unwrap();
    assert!(
        c < 40.0 && c > 36.0,
        "moved ~2.5 mm in 0.5 s, then stopped: {c}"
    );
    let stop = emu.events().try_iter().find_map(|e| match e {
        EmulatorEvent::AxisStop { fault, .. } => Some(fault),
        _ => None,
    });
    assert_eq!(stop, Some("watchdog"));
}

#[test]
fn missed_steps_are_reported_as_a_position_mismatch() {
    let emu = emulator(mech());
    let mut s = open(&emu, 300.0);
    s.home(T).unwrap();
    emu.axis_miss_steps(40);
    let e = s.move_to(20.0, T).unwrap_err();
    match &e {
        StageError::Fault {
            state: AxisState::Fault { reason },
            ..
        } => assert!(reason.contains("position mismatch"), "{reason}"),
        other => panic!("expected a position mismatch, got {other}"),
    }
    assert_eq!(s.status().unwrap().position_mm, None);
    // Without an encoder the board cannot tell: the move ends, 40 steps short in truth.
    let emu = emulator(AxisMechanics {
        encoder: false,
        ..mech()
    });
    let mut s = open(&emu, 300.0);
    s.home(T).unwrap();
    s.move_to(5.0, T).unwrap();
    let c5 = emu.axis_carriage_mm().unwrap();
    emu.axis_miss_steps(40);
    s.move_to(20.0, T).unwrap();
    let c20 = emu.axis_carriage_mm().unwrap();
    assert!(
        (c20 - c5 - (15.0 - 40.0 * 0.003_125)).abs() < 1e-6,
        "{}",
        c20 - c5
    );
}

#[test]
fn laser_and_axis_share_one_link_and_a_board_without_axis_is_named() {
    let emu = emulator(mech());
    let ctl = Arc::new(LaserController::open(emu.port_path()).unwrap());
    let mut s = TgcStage::from_controller(ctl.clone()).unwrap();
    s.set_config(fast(300.0)).unwrap();
    ctl.on().unwrap();
    s.home(T).unwrap();
    s.move_to(12.5, T).unwrap();
    assert!(
        ctl.status().unwrap().laser_on,
        "the laser stayed on through the moves"
    );
    assert!(emu.laser_on());
    ctl.off().unwrap();
    assert!(
        s.info().firmware.contains("protocol 2"),
        "{}",
        s.info().firmware
    );

    let bare = Emulator::start(EmulatorConfig {
        axis: None,
        ..EmulatorConfig::default()
    })
    .unwrap();
    let e = TgcStage::open(&bare.port_path().display().to_string()).unwrap_err();
    assert!(e.to_string().contains("no axis fitted"), "{e}");
    let e = TgcStage::open("/dev/does-not-exist-tg").unwrap_err();
    assert!(e.to_string().contains("/dev/does-not-exist-tg"), "{e}");
}

#[test]
fn a_stop_request_stops_a_move_where_it_is() {
    let emu = emulator(mech());
    let mut s = open(&emu, 300.0);
    s.home(T).expect("home");
    crate::stage_grbl::stop_mid_move(&mut s);
    std::thread::sleep(Duration::from_millis(400));
    let st = s.status().unwrap();
    assert_eq!(st.state, AxisState::Idle, "{st:?}");
    let p = st.position_mm.expect("still homed");
    assert!(p > 1.0 && p < 60.0, "stopped at {p}");
    // The stage goes on from where it stopped.
    assert_eq!(s.move_to(10.0, T).unwrap().position_mm, Some(10.0));
}
