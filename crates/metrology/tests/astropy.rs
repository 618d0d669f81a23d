//! FITS files written here are read identically by astropy. Needs `python3` with astropy
//! (`pip install astropy`), hence ignored by default:
//! `cargo test -p tessera-metrology --test astropy -- --ignored`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

use tessera_metrology::Camera;
use tessera_metrology::fits::{FitsFormat, write_fits};

#[test]
#[ignore = "needs python3 with astropy; .ci/run installs it and runs this"]
fn fits_is_read_identically_by_astropy() {
    let mut cam = Camera::covering(20.0);
    cam.exposure.date_obs = Some("2031-05-04T03:02:01.500".into());
    let mut image = cam
        .render(&[[1.0, 2.0], [-3.0, 4.5]], &[[0.0, 0.0]], 9)
        .unwrap();
    cam.record_model(&mut image.meta);
    let dir = std::env::temp_dir().join(format!("tessera-astropy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/check_fits_astropy.py");
    for (format, bitpix) in [(FitsFormat::UInt16, 16), (FitsFormat::Float32, -32)] {
        let path = dir.join(format!("img{bitpix}.fits"));
        write_fits(&path, &image, format).unwrap();
        let out = Command::new("python3")
            .arg(script)
            .arg(&path)
            .output()
            .expect("python3 runs");
        assert!(
            out.status.success(),
            "astropy failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8(out.stdout).unwrap();
        let get = |key: &str| -> String {
            let k = format!("\"{key}\": ");
            let start = text.find(&k).unwrap() + k.len();
            let rest = &text[start..];
            let end = rest.find([',', '}']).unwrap();
            rest[..end].trim().to_string()
        };
        assert_eq!(get("hdus"), "1");
        assert_eq!(get("bitpix"), bitpix.to_string());
        assert_eq!(get("exptime"), "1.0");
        assert_eq!(get("date_obs"), "\"2031-05-04T03:02:01.500\"");
        let sum: f64 = image.data().iter().map(|&v| f64::from(v)).sum();
        let theirs: f64 = get("sum").parse().unwrap();
        assert!((theirs - sum).abs() < 1e-6 * sum, "{theirs} vs {sum}");
        assert!(
            text.contains(&format!(
                "\"shape\": [{}, {}]",
                image.height(),
                image.width()
            )),
            "{text}"
        );
        let last: f64 = get("last").parse().unwrap();
        assert_eq!(last, f64::from(*image.data().last().unwrap()));
    }
    std::fs::remove_dir_all(&dir).ok();
}
