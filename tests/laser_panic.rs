//! Panics switch the laser off once the program's hooks are installed (`app::shutdown::install`,
//! as main does). In a binary of its own, because the panic hook acts on every controller of the
//! process (it would switch off the lasers of concurrently running tests).

use std::time::{Duration, Instant};
use threadgauge::driver::laser::protocol::Reason;
use threadgauge::driver::laser::{
    Emulator, EmulatorConfig, EmulatorEvent, LaserConfig, LaserController, PortTarget,
};

fn cfg() -> LaserConfig {
    LaserConfig {
        banner_timeout: Duration::from_millis(1000),
        ..LaserConfig::default()
    }
}

fn last_laser_event(emu: &Emulator) -> Option<(bool, Reason)> {
    let mut last = None;
    while let Ok(e) = emu.events().try_recv() {
        if let EmulatorEvent::Laser { on, reason, .. } = e {
            last = Some((on, reason));
        }
    }
    last
}

fn wait_off(emu: &Emulator, timeout: Duration) {
    let t0 = Instant::now();
    while emu.laser_on() {
        assert!(t0.elapsed() < timeout, "laser still on after {timeout:?}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn panics_switch_the_laser_off() {
    threadgauge::app::shutdown::install().expect("shutdown hooks");
    let emu = Emulator::start(EmulatorConfig::default()).expect("emulator");

    // 1. A panic while the controller is owned by the panicking code: unwinding drops it.
    let path = emu.port_path();
    let r = std::panic::catch_unwind(move || {
        let laser = LaserController::open_with(PortTarget::Path(path), cfg()).unwrap();
        laser.on().unwrap();
        panic!("simulated crash with the laser on");
    });
    assert!(r.is_err());
    wait_off(&emu, Duration::from_millis(300));
    assert_eq!(last_laser_event(&emu), Some((false, Reason::Command)));

    // 2. A panic on another thread while the controller lives on: only the panic hook can act.
    let laser = LaserController::open_with(PortTarget::Path(emu.port_path()), cfg()).unwrap();
    laser.on().unwrap();
    assert!(emu.laser_on());
    let r = std::thread::spawn(|| panic!("simulated crash in a worker thread")).join();
    assert!(r.is_err());
    wait_off(&emu, Duration::from_millis(500));
    assert_eq!(last_laser_event(&emu), Some((false, Reason::Command)));
    // The laser stays latched off, and the process is asked to stop.
    let refused = laser.on().expect_err("ON after a panic must be refused");
    assert!(refused.to_string().contains("latched off"), "{refused}");
    assert!(!emu.laser_on());
    assert_eq!(
        threadgauge::app::shutdown::cause(),
        Some(threadgauge::app::shutdown::Cause::Panic)
    );
    assert!(threadgauge::app::shutdown::stop_flag().load(std::sync::atomic::Ordering::SeqCst));
    drop(laser);
}
