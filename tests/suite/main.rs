//! The integration tests, one module per area, in one test binary: one link instead of fifty,
//! and the tests of every area spread over both cores (the suite's build and run time,
//! docs/architecture.md "Build time"). Each module keeps its fixtures in its own statics, made
//! once per run. Tests with process-wide effects or timing under load keep binaries of their
//! own: the allocation counters (tests/acquire_alloc.rs, tests/params_alloc.rs: the counting
//! allocator is the process's), the panic hook and stop flag (tests/laser_panic.rs), libaravis's
//! in-process Fake interface (tests/camera_genicam.rs, tests/laser_state.rs,
//! tests/calib_capture.rs), and the watchdog, kill, signal and drop-accounting tests whose
//! deadlines assume an otherwise idle process (tests/laser_link.rs, tests/laser_kill.rs,
//! tests/shutdown_signals.rs, tests/acquire_accounting.rs), and the operator station in a real
//! browser (tests/station_browser.rs: its drop count before and after a browser leaves assumes
//! nothing else loads the machine).

mod accuracy_e2e;
#[path = "../acquire_support/mod.rs"]
mod acquire_support;
mod app_rig;
mod app_workflows;
mod calib_cli;
#[path = "../calib_common/mod.rs"]
mod calib_common;
mod calib_faces;
mod calib_opencv_samples;
mod calib_twin;
mod calib_verify_dots;
mod calib_zhang;
mod camera_record;
mod camera_run;
mod camera_sim;
mod capture_record;
mod extract_accuracy;
mod extract_photo;
#[path = "../extract_support/mod.rs"]
mod extract_support;
mod extract_twin;
mod fuzz_inputs;
#[path = "../fuzz_support/mod.rs"]
mod fuzz_support;
mod input_checks;
mod laser_firmware;
mod laser_protocol;
mod laser_pty;
mod layering;
mod measure_cli;
#[path = "../measure_common/mod.rs"]
mod measure_common;
mod measure_synthetic;
mod measure_twin_buttress;
mod measure_twin_multi;
mod measure_twin_single;
mod optics_core;
mod optics_design;
mod pipeline_worker;
mod report;
mod scan_anomaly;
mod scan_cli;
mod scan_stitch;
mod scan_twin;
mod sim_capture;
mod sim_render;
mod sim_ring;
mod sim_scan;
mod stage_cli;
mod stage_grbl;
mod stage_protocol;
mod stage_sim;
mod stage_tgc;
mod station_api;
mod station_bench;
#[path = "../station_support/mod.rs"]
mod station_support;
mod store_cli;
mod store_records;
mod store_spc;
#[path = "../store_support/mod.rs"]
mod store_support;
mod store_sync;
mod udev_rules;
