//! The solver alone on Zhang's published data set (MSR-TR-98-71): 5 views of 256 corners.

use nalgebra::{Point2, Point3};
use threadgauge::calib::camera::{calibrate_camera, SolveOptions, View};

const DIR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/reference-data/zhang1998"
);

fn numbers(path: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| {
        panic!("reference data {path} missing ({e}): needs ../shared/reference-data")
    });
    text.split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .unwrap_or_else(|_| panic!("{path}: bad number {t}"))
        })
        .collect()
}

fn views() -> Vec<View> {
    let model = numbers(&format!("{DIR}/Model.txt"));
    let obj: Vec<Point3<f64>> = model
        .chunks(2)
        .map(|c| Point3::new(c[0], c[1], 0.0))
        .collect();
    assert_eq!(obj.len(), 256);
    (1..=5)
        .map(|i| {
            let d = numbers(&format!("{DIR}/data{i}.txt"));
            let img: Vec<Point2<f64>> = d.chunks(2).map(|c| Point2::new(c[0], c[1])).collect();
            assert_eq!(img.len(), 256);
            View {
                name: format!("data{i}.txt"),
                image_points: img,
                object_points: obj.clone(),
            }
        })
        .collect()
}

#[test]
fn zhang_model_reproduces_the_published_calibration() {
    let cal = calibrate_camera(&views(), [640, 480], [319.5, 239.5], &SolveOptions::zhang())
        .expect("calibration");
    let k = cal.intrinsics;
    eprintln!(
        "zhang model: {k:?} rms {} px, std {:?}",
        cal.rms_px, cal.std_devs
    );
    // Published: alpha 832.5, beta 832.53, gamma 0.2045, u0 303.959, v0 206.585,
    // k1 -0.228601, k2 0.190353.
    assert!((k.fx / 832.5 - 1.0).abs() < 0.002, "fx {}", k.fx);
    assert!((k.fy / 832.53 - 1.0).abs() < 0.002, "fy {}", k.fy);
    assert!((k.cx - 303.959).abs() < 1.0, "cx {}", k.cx);
    assert!((k.cy - 206.585).abs() < 1.0, "cy {}", k.cy);
    assert!((k.dist[0] - -0.228601).abs() < 0.01, "k1 {}", k.dist[0]);
    assert!((k.dist[1] - 0.190353).abs() < 0.03, "k2 {}", k.dist[1]);
    assert!(cal.rms_px < 0.5, "rms {}", cal.rms_px);
    assert_eq!(cal.per_image_rms_px.len(), 5);
    assert!(
        cal.std_devs[0] > 0.0 && cal.std_devs[0] < 5.0,
        "std fx {}",
        cal.std_devs[0]
    );
}

#[test]
fn brown_conrady_model_stays_close_on_the_same_data() {
    let cal = calibrate_camera(
        &views(),
        [640, 480],
        [319.5, 239.5],
        &SolveOptions::brown_conrady(),
    )
    .expect("calibration");
    let k = cal.intrinsics;
    eprintln!("brown-conrady: {k:?} rms {} px", cal.rms_px);
    assert!((k.fx / 832.5 - 1.0).abs() < 0.01, "fx {}", k.fx);
    assert!((k.cx - 303.959).abs() < 5.0, "cx {}", k.cx);
    assert!(cal.outliers.is_empty(), "outliers {:?}", cal.outliers);
}

#[test]
fn too_few_views_is_a_clear_error() {
    let v = views();
    let e = calibrate_camera(&v[..2], [640, 480], [319.5, 239.5], &SolveOptions::zhang())
        .expect_err("two views must be refused");
    let msg = e.to_string();
    assert!(
        msg.contains("found 2") && msg.contains("at least 3"),
        "{msg}"
    );
}
