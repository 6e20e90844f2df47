//! The host driver against the emulator over a real pseudo-terminal: every command round-trips,
//! safety rules hold, a noisy line (1 % of bytes corrupted both ways) never gives a wrong state,
//! and the driver finds the board again after a USB re-enumeration.

use std::io::{Read, Write};
use std::time::{Duration, Instant};
use threadgauge::driver::laser::protocol::{faults, Reason, StatusCode};
use threadgauge::driver::laser::{
    Emulator, EmulatorConfig, EmulatorEvent, LaserConfig, LaserController, LaserError, PortTarget,
};

fn fast_cfg() -> LaserConfig {
    LaserConfig {
        banner_timeout: Duration::from_millis(1000),
        ..LaserConfig::default()
    }
}

fn open(emu: &Emulator) -> LaserController {
    LaserController::open_with(PortTarget::Path(emu.port_path()), fast_cfg())
        .unwrap_or_else(|e| panic!("open {}: {e}", emu.port_path().display()))
}

fn laser_events(emu: &Emulator) -> Vec<(f64, bool, Reason)> {
    let mut v = Vec::new();
    while let Ok(e) = emu.events().try_recv() {
        if let EmulatorEvent::Laser { t_ms, on, reason } = e {
            v.push((t_ms, on, reason));
        }
    }
    v
}

fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn every_command_round_trips() {
    let emu = Emulator::start(EmulatorConfig::default()).expect("emulator");
    let laser = open(&emu);
    let hello = laser.hello().expect("hello");
    assert_eq!(hello.serial, "TG-EMU-0001");
    assert_eq!(hello.watchdog_ms, 500);
    assert_eq!(hello.firmware_string(), "1.2.0");

    let s = laser.status().unwrap();
    assert!(!s.laser_on && !s.interlock_open);
    assert_eq!(s.last_reason, Reason::Boot);
    assert!((s.temperature_c() - 31.25).abs() < 1e-9);

    laser.on().unwrap();
    assert!(emu.laser_on());
    assert!(laser.status().unwrap().laser_on);
    assert!(laser.heartbeat().unwrap());
    // PULSE is refused while the laser is on (§5) and the state is unchanged.
    let e = laser.pulse(100).unwrap_err();
    assert_eq!(e.refused_status(), Some(StatusCode::BadState), "{e}");
    assert!(emu.laser_on());

    laser.off().unwrap();
    assert!(!emu.laser_on());
    assert_eq!(laser.set_power(750).unwrap(), 750);
    assert_eq!(laser.status().unwrap().power_permille, 750);
    let e = laser.set_power(1001).unwrap_err();
    assert_eq!(e.refused_status(), Some(StatusCode::BadArgument), "{e}");

    laser.pulse(20_000).unwrap();
    assert!(emu.laser_on(), "pulse under way");
    wait_until("pulse end", Duration::from_secs(1), || !emu.laser_on());

    assert_eq!(laser.trigger(500, 300_000).unwrap(), 1);
    // A second trigger while the strobe is still on is refused (§5), then accepted after it.
    assert_eq!(
        laser.trigger(0, 0).unwrap_err().refused_status(),
        Some(StatusCode::BadState)
    );
    wait_until("strobe end", Duration::from_secs(1), || !emu.laser_on());
    assert_eq!(laser.trigger(0, 0).unwrap(), 2);
    assert_eq!(emu.trigger_count(), 2);
    wait_until("strobe end", Duration::from_secs(1), || !emu.laser_on());
    let s = laser.status().unwrap();
    assert_eq!(s.trigger_count, 2);

    drop(laser);
    let ev = laser_events(&emu);
    let seq: Vec<(bool, Reason)> = ev.iter().map(|e| (e.1, e.2)).collect();
    assert_eq!(
        seq,
        vec![
            (true, Reason::Command),
            (false, Reason::Command),
            (true, Reason::Pulse),
            (false, Reason::Pulse),
            (true, Reason::Trigger),
            (false, Reason::Trigger),
        ]
    );
    // 20 ms pulse measured on the emulator clock.
    let pulse_ms = ev[3].0 - ev[2].0;
    assert!(
        (19.0..=40.0).contains(&pulse_ms),
        "pulse lasted {pulse_ms} ms"
    );
}

#[test]
fn interlock_refuses_on_and_cuts_the_laser() {
    let emu = Emulator::start(EmulatorConfig {
        interlock_open: true,
        ..EmulatorConfig::default()
    })
    .expect("emulator");
    let laser = open(&emu);
    let e = laser.on().unwrap_err();
    assert_eq!(e.refused_status(), Some(StatusCode::InterlockOpen), "{e}");
    assert!(e.to_string().contains("interlock open"), "{e}");
    assert!(!emu.laser_on());
    assert!(laser.status().unwrap().faults & faults::INTERLOCK_OPEN != 0);
    let e = laser.pulse(10).unwrap_err();
    assert_eq!(e.refused_status(), Some(StatusCode::InterlockOpen));

    emu.set_interlock_open(false);
    laser.on().unwrap();
    assert!(emu.laser_on());
    emu.set_interlock_open(true);
    assert!(!emu.laser_on(), "interlock must cut the laser at once");
    wait_until("EVENT frame", Duration::from_secs(2), || {
        laser.last_event().is_some()
    });
    let ev = laser.last_event().unwrap();
    assert!(!ev.laser_on);
    assert_eq!(ev.reason, Reason::Interlock);
    let s = laser.status().unwrap();
    assert!(!s.laser_on);
    assert_eq!(s.last_reason, Reason::Interlock);
}

#[test]
fn over_temperature_is_a_fault() {
    let emu = Emulator::start(EmulatorConfig::default()).expect("emulator");
    let laser = open(&emu);
    laser.on().unwrap();
    emu.set_temperature_c(56.0);
    assert!(!emu.laser_on());
    let e = laser.on().unwrap_err();
    assert_eq!(e.refused_status(), Some(StatusCode::Fault), "{e}");
    emu.set_temperature_c(52.0); // hysteresis: still too hot
    assert_eq!(
        laser.on().unwrap_err().refused_status(),
        Some(StatusCode::Fault)
    );
    emu.set_temperature_c(45.0);
    laser.on().unwrap();
    assert!(emu.laser_on());
}

/// Raw pty access with the document's bytes: the watchdog switches the laser off after 500 ms.
#[test]
fn watchdog_switches_off_without_heartbeat() {
    let emu = Emulator::start(EmulatorConfig::default()).expect("emulator");
    let mut port = serialport::new(emu.port_path().to_string_lossy(), 115_200)
        .timeout(Duration::from_millis(500))
        .open()
        .expect("open pty");
    std::thread::sleep(Duration::from_millis(150)); // boot
    let mut junk = [0u8; 256];
    let _ = port.read(&mut junk); // banner
                                  // V2 of hw/PROTOCOL.md: LASER ON, SEQ 2.
    port.write_all(&[0x00, 0x07, 0x02, 0x02, 0x01, 0x01, 0xD8, 0x24, 0x00])
        .unwrap();
    wait_until("laser on", Duration::from_secs(1), || emu.laser_on());
    wait_until("watchdog", Duration::from_secs(2), || !emu.laser_on());
    let ev = laser_events(&emu);
    assert_eq!(ev.len(), 2, "{ev:?}");
    assert_eq!((ev[0].1, ev[0].2), (true, Reason::Command));
    assert_eq!((ev[1].1, ev[1].2), (false, Reason::Watchdog));
    let dt = ev[1].0 - ev[0].0;
    assert!(
        (500.0..=560.0).contains(&dt),
        "watchdog fired after {dt} ms"
    );
}

/// 1 % of bytes corrupted in both directions: every command either succeeds with the true
/// result or fails cleanly; the host never believes a state the controller is not in.
#[test]
fn noisy_line_never_gives_a_wrong_state() {
    let emu = Emulator::start(EmulatorConfig {
        corrupt_rate: 0.01,
        seed: 7,
        ..EmulatorConfig::default()
    })
    .expect("emulator");
    let laser = {
        // Opening itself may need retries on a noisy line.
        let mut tries = 0;
        loop {
            match LaserController::open_with(PortTarget::Path(emu.port_path()), fast_cfg()) {
                Ok(l) => break l,
                Err(e) => {
                    tries += 1;
                    assert!(tries < 5, "could not open over the noisy line: {e}");
                }
            }
        }
    };
    let mut ok = 0;
    let mut clean_errors = 0;
    let mut triggers_acknowledged = 0u32;
    for i in 0..240u32 {
        let before_triggers = emu.trigger_count();
        let r: Result<(), LaserError> = match i % 6 {
            0 => laser
                .on()
                .map(|_| assert!(emu.laser_on(), "ON acknowledged but laser off")),
            1 => laser.status().map(|s| {
                assert_eq!(s.laser_on, emu.laser_on(), "STATUS laser state");
                assert_eq!(s.trigger_count, emu.trigger_count(), "STATUS trigger count");
            }),
            2 => laser.trigger(0, 0).map(|n| {
                triggers_acknowledged += 1;
                assert_eq!(n, emu.trigger_count(), "TRIGGER count");
                assert_eq!(n, before_triggers + 1, "a retried TRIGGER fired twice");
            }),
            3 => laser
                .off()
                .map(|_| assert!(!emu.laser_on(), "OFF acknowledged but laser on")),
            4 => laser
                .set_power(500 + i as u16)
                .map(|p| assert_eq!(p, 500 + i as u16)),
            _ => laser.heartbeat().map(|on| assert_eq!(on, emu.laser_on())),
        };
        match r {
            Ok(()) => ok += 1,
            Err(LaserError::NoReply { .. }) => clean_errors += 1,
            Err(e) => panic!("command {i}: unexpected error {e}"),
        }
    }
    let stats = laser.stats();
    eprintln!(
        "noisy line: {ok} ok, {clean_errors} clean errors, {} retries, {} bad frames at host, \
         {} at emulator, {triggers_acknowledged} triggers",
        stats.retries,
        stats.bad_frames,
        emu.rx_bad()
    );
    assert!(ok >= 220, "only {ok} of 240 commands succeeded");
    assert!(
        stats.bad_frames > 0 && emu.rx_bad() > 0,
        "no corruption happened: {stats:?}"
    );
    assert!(stats.retries > 0);
}

/// Dropped and late replies: retries carry the same SEQ, so a retried PULSE fires once.
#[test]
fn dropped_and_late_replies_do_not_repeat_commands() {
    let emu = Emulator::start(EmulatorConfig {
        drop_rate: 0.3,
        delay_ms: 20,
        seed: 3,
        ..EmulatorConfig::default()
    })
    .expect("emulator");
    let laser = LaserController::open_with(
        PortTarget::Path(emu.port_path()),
        LaserConfig {
            retries: 8,
            ..fast_cfg()
        },
    )
    .expect("open");
    let _ = laser_events(&emu);
    let mut pulses = 0;
    for _ in 0..10 {
        laser.pulse(2_000).unwrap();
        pulses += 1;
        wait_until("pulse end", Duration::from_secs(1), || !emu.laser_on());
    }
    for k in 1..=10u32 {
        assert_eq!(laser.trigger(0, 0).unwrap(), k);
    }
    let ev = laser_events(&emu);
    let fired = ev.iter().filter(|e| e.1 && e.2 == Reason::Pulse).count();
    assert_eq!(fired, pulses, "pulses fired {fired}, commanded {pulses}");
    assert!(
        laser.stats().retries > 0,
        "no reply was dropped: {:?}",
        laser.stats()
    );
}

/// Unplug/replug: the pty vanishes and reappears under a new name behind the same symlink.
#[test]
fn reconnects_after_reenumeration() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("laser");
    let emu = Emulator::start(EmulatorConfig {
        link: Some(link.clone()),
        ..EmulatorConfig::default()
    })
    .expect("emulator");
    let laser = open(&emu);
    laser.on().unwrap();
    emu.reenumerate();
    // The new pty may reuse the old name once the host has closed it: wait for the event.
    let mut ptys = 0;
    wait_until("new pty", Duration::from_secs(5), || {
        while let Ok(e) = emu.events().try_recv() {
            if matches!(e, EmulatorEvent::Pty { .. }) {
                ptys += 1;
            }
        }
        ptys >= 2
    });
    assert!(
        !emu.laser_on(),
        "a re-enumerated board has been power-cycled"
    );
    let s = laser.status().expect("status after re-enumeration");
    assert!(!s.laser_on);
    assert_eq!(s.last_reason, Reason::Boot);
    assert!(laser.take_resets() >= 1);
    assert!(laser.stats().reconnects >= 1);
    assert_eq!(laser.port_name(), link.display().to_string());
    laser.on().unwrap();
    assert!(emu.laser_on());
}

#[test]
fn drop_switches_the_laser_off() {
    let emu = Emulator::start(EmulatorConfig::default()).expect("emulator");
    {
        let laser = open(&emu);
        laser.on().unwrap();
        assert!(emu.laser_on());
    }
    assert!(!emu.laser_on(), "drop must switch the laser off");
    let ev = laser_events(&emu);
    assert_eq!(
        ev.last().map(|e| (e.1, e.2)),
        Some((false, Reason::Command))
    );
}

#[test]
fn missing_port_names_what_exists() {
    let e = LaserController::open("/nonexistent/threadgauge-laser").unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("/nonexistent/threadgauge-laser"), "{msg}");
    assert!(msg.contains("serial ports present"), "{msg}");
}

#[test]
fn drop_does_not_wait_for_a_vanished_board() {
    let emu = Emulator::start(EmulatorConfig::default()).expect("emulator");
    let laser = open(&emu);
    laser.on().unwrap();
    emu.stop(); // the board is gone (its pty closed); a power loss also cuts the laser
                // Let the heartbeat thread notice and start looking for the board again.
    std::thread::sleep(Duration::from_millis(400));
    let t0 = Instant::now();
    drop(laser);
    let took = t0.elapsed();
    assert!(
        took < Duration::from_millis(1500),
        "drop blocked for {took:?} on a vanished board"
    );
}

/// §4 duplicate suppression on the bare state machine (no pty), clocked by hand.
#[test]
fn retries_of_pulse_and_trigger_are_answered_from_memory_only() {
    use threadgauge::driver::laser::emulator::ControllerCore;
    use threadgauge::driver::laser::protocol::Request;
    let mut c = ControllerCore::new(&EmulatorConfig::default(), 0);
    let trig = Request::Trigger {
        delay_us: 0,
        strobe_us: 0,
    };
    let r1 = c.handle(1_000, &trig.to_frame(5)).unwrap();
    let r2 = c.handle(2_000, &trig.to_frame(5)).unwrap(); // retransmission
    assert_eq!(r1, r2);
    assert_eq!(c.trigger_count(), 1, "a retried TRIGGER fired twice");
    // LASER ON, then the watchdog trips; a retried ON must switch it on again (idempotent).
    let on = Request::Laser(true).to_frame(6);
    c.handle(3_000, &on).unwrap();
    assert!(c.laser_on());
    c.tick(600_000);
    assert!(!c.laser_on(), "watchdog");
    let again = c.handle(601_000, &on).unwrap();
    assert_eq!(again.data, vec![0x00, 0x01]);
    assert!(c.laser_on());
    // A retried PULSE after a safety off is still answered from memory: it fired once.
    c.handle(602_000, &Request::Laser(false).to_frame(7))
        .unwrap();
    let pulse = Request::Pulse { duration_us: 500 }.to_frame(8);
    c.handle(603_000, &pulse).unwrap();
    assert!(c.laser_on());
    c.set_interlock_open(603_100, true);
    assert!(!c.laser_on());
    let retry = c.handle(603_200, &pulse).unwrap();
    assert_eq!(retry.data, vec![0x00]);
    assert!(!c.laser_on(), "a retried PULSE fired again");
    // The same SEQ and bytes after another request in between is a new request (seq wrap).
    c.set_interlock_open(603_300, false);
    c.handle(604_000, &Request::Heartbeat.to_frame(9)).unwrap();
    c.handle(605_000, &trig.to_frame(5)).unwrap();
    assert_eq!(c.trigger_count(), 2);
}
