//! The twin's stage (`sim`): the registry hands out its pose handle, the true carriage pose is
//! `StageErrors::pose` of the commanded position and the direction it was reached from, and the
//! stage's own clock accounts realistic move times without spending them.

use std::time::{Duration, Instant};
use threadgauge::driver::stage::AxisState;
use threadgauge::sim::stage::{Approach, StageErrors};

const T: Duration = Duration::from_secs(600);

#[test]
fn sim_stage_poses_follow_the_stage_errors() {
    let mut opened = threadgauge::app::stages::open("sim:seed=3").expect("open sim");
    let twin = opened.twin.clone().expect("the twin's handle");
    assert!(opened.stage.status().unwrap().state == AxisState::NotHomed);
    assert!(twin.pose().is_none());
    opened.stage.home(T).unwrap();
    let errors = StageErrors::reference(3);
    assert_eq!(twin.config().errors, errors);
    let wall = Instant::now();
    let path = [10.0, 35.5, 60.0, 35.5, 12.0, 250.0];
    let mut last = 0.0;
    for &z in &path {
        let st = opened.stage.move_to(z, T).unwrap();
        assert_eq!(st.position_mm, Some(z));
        let approach = if z > last {
            Approach::FromBelow
        } else {
            Approach::FromAbove
        };
        assert_eq!(twin.pose(), Some(errors.pose(z, approach)), "at {z}");
        last = z;
    }
    // The same position from both sides differs by the backlash (plus nothing else).
    let up = errors.pose(35.5, Approach::FromBelow).axial_mm;
    let down = errors.pose(35.5, Approach::FromAbove).axial_mm;
    assert!((down - up - 0.030).abs() < 1e-12);
    // 238 mm of the last move alone take about 12 s at 20 mm/s on the stage's clock.
    assert!(twin.clock_s() > 238.0 / 20.0, "{}", twin.clock_s());
    assert!(
        wall.elapsed().as_secs_f64() < twin.clock_s() / 4.0,
        "simulated time is not slept"
    );
    // Real backends have no twin.
    let e = threadgauge::app::stages::open("grbl:/dev/no-such-port")
        .err()
        .expect("no such port");
    assert!(e.to_string().contains("/dev/no-such-port"));
}
