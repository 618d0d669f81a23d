use super::*;

fn sample() -> Image {
    let mut img = Image::from_data(5, 3, (0..15).map(|v| (v * 1000) as f32).collect()).unwrap();
    img.meta.exposure_s = Some(1.5);
    img.meta.gain_e_per_adu = Some(1.25);
    img.meta.read_noise_e = Some(4.5);
    img.meta.saturation_adu = Some(61000.0);
    img.meta.bias_adu = Some(1000.0);
    img.meta.date_obs = Some("2031-05-04T03:02:01.250".into());
    img.meta.instrument = Some("TEST'CAM".into());
    img.meta
        .extra
        .push(("LAYOUT".into(), "'wst     '".into(), "layout".into()));
    img
}

#[test]
fn uint16_round_trip_keeps_pixels_and_header() {
    let img = sample();
    let bytes = encode_fits(&img, FitsFormat::UInt16).unwrap();
    assert_eq!(bytes.len() % 2880, 0);
    assert_eq!(bytes.len(), 2 * 2880);
    let back = decode_fits(&bytes).unwrap();
    assert_eq!(back.data(), img.data());
    assert_eq!(back.meta.exposure_s, Some(1.5));
    assert_eq!(back.meta.gain_e_per_adu, Some(1.25));
    assert_eq!(back.meta.read_noise_e, Some(4.5));
    assert_eq!(back.meta.saturation_adu, Some(61000.0));
    assert_eq!(
        back.meta.date_obs.as_deref(),
        Some("2031-05-04T03:02:01.250")
    );
    assert_eq!(back.meta.instrument.as_deref(), Some("TEST'CAM"));
    assert!(
        back.meta
            .extra
            .iter()
            .any(|(k, v, _)| k == "LAYOUT" && v.contains("wst"))
    );
}

#[test]
fn float32_round_trip_is_exact() {
    let mut img = sample();
    img.data_mut()[3] = -1.25;
    img.data_mut()[4] = f32::NAN;
    let bytes = encode_fits(&img, FitsFormat::Float32).unwrap();
    let back = decode_fits(&bytes).unwrap();
    assert_eq!(back.data()[3], -1.25);
    assert!(back.data()[4].is_nan());
    assert_eq!(back.data()[14], 14000.0);
}

#[test]
fn header_is_standard_text() {
    let bytes = encode_fits(&sample(), FitsFormat::UInt16).unwrap();
    let header = std::str::from_utf8(&bytes[..2880]).unwrap();
    let cards: Vec<&str> = (0..36).map(|i| &header[i * 80..(i + 1) * 80]).collect();
    assert!(cards[0].starts_with("SIMPLE  =                    T"));
    assert!(cards[1].starts_with("BITPIX  =                   16"));
    assert!(cards[2].starts_with("NAXIS   =                    2"));
    assert!(cards[3].starts_with("NAXIS1  =                    5"));
    assert!(cards[4].starts_with("NAXIS2  =                    3"));
    assert!(
        cards
            .iter()
            .any(|c| c.starts_with("BZERO   =              32768.0"))
    );
    assert!(cards.iter().any(|c| c.trim_end() == "END"));
}

#[test]
fn out_of_range_pixels_refuse_uint16() {
    let mut img = sample();
    img.data_mut()[0] = -3.0;
    let err = encode_fits(&img, FitsFormat::UInt16)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("pixel (0, 0)") && err.contains("32-bit float"),
        "{err}"
    );
}

#[test]
fn bad_date_is_refused() {
    let mut img = sample();
    img.meta.date_obs = Some("yesterday".into());
    assert!(encode_fits(&img, FitsFormat::UInt16).is_err());
    assert!(validate_date_obs("2024-02-29").is_ok());
    assert!(validate_date_obs("2024-02-29T12:00:00").is_ok());
    assert!(validate_date_obs("2024-02-29T12:00").is_err());
}

#[test]
fn damaged_and_foreign_files_say_what_is_wrong() {
    let good = encode_fits(&sample(), FitsFormat::UInt16).unwrap();
    let msg = |b: &[u8]| decode_fits(b).unwrap_err().to_string();

    assert!(msg(b"\x89PNG\r\n\x1a\n....").contains("starts with"));
    assert!(msg(&good[..2880]).contains("truncated"));
    assert!(msg(&good[..1000]).contains("truncated"));

    let mut bad = good.clone();
    bad[85] = 0xff; // inside card 2
    assert!(msg(&bad).contains("not printable ASCII"));

    let mut cube = good.clone();
    cube[160..240].copy_from_slice(&header::format_card("NAXIS", &header::fmt_integer(1), ""));
    let m = msg(&cube);
    assert!(m.contains("axes"), "{m}");

    let mut bitpix = good.clone();
    bitpix[80..160].copy_from_slice(&header::format_card("BITPIX", &header::fmt_integer(12), ""));
    assert!(msg(&bitpix).contains("BITPIX"));

    let mut noend = good.clone();
    for b in noend[..2880].chunks_mut(80) {
        if b.starts_with(b"END ") {
            b.copy_from_slice(&[b' '; 80]);
        }
    }
    assert!(msg(&noend[..2880]).contains("truncated"));
}

#[test]
fn image_in_first_extension_is_found() {
    // primary HDU with NAXIS = 0, then an IMAGE extension
    let mut bytes = Vec::new();
    for (k, v) in [
        ("SIMPLE", header::fmt_logical(true)),
        ("BITPIX", header::fmt_integer(8)),
        ("NAXIS", header::fmt_integer(0)),
        ("EXTEND", header::fmt_logical(true)),
    ] {
        bytes.extend_from_slice(&header::format_card(k, &v, ""));
    }
    let mut end = [b' '; 80];
    end[..3].copy_from_slice(b"END");
    bytes.extend_from_slice(&end);
    bytes.resize(2880, b' ');
    for (k, v) in [
        ("XTENSION", header::fmt_text("IMAGE")),
        ("BITPIX", header::fmt_integer(-64)),
        ("NAXIS", header::fmt_integer(2)),
        ("NAXIS1", header::fmt_integer(2)),
        ("NAXIS2", header::fmt_integer(2)),
        ("PCOUNT", header::fmt_integer(0)),
        ("GCOUNT", header::fmt_integer(1)),
        ("EXPTIME", header::fmt_real(3.0)),
    ] {
        bytes.extend_from_slice(&header::format_card(k, &v, ""));
    }
    bytes.extend_from_slice(&end);
    bytes.resize(2 * 2880, b' ');
    for v in [1.0f64, 2.0, 3.0, 4.5] {
        bytes.extend_from_slice(&v.to_be_bytes());
    }
    bytes.resize(3 * 2880, 0);
    let img = decode_fits(&bytes).unwrap();
    assert_eq!(img.data(), &[1.0, 2.0, 3.0, 4.5]);
    assert_eq!(img.meta.exposure_s, Some(3.0));

    // the same file cut after the primary header: no image
    let m = decode_fits(&bytes[..2880]).unwrap_err().to_string();
    assert!(m.contains("no image"), "{m}");
}

/// A primary HDU without data followed by one extension with the given cards (no data).
fn with_extension(cards: &[(&str, String)]) -> Vec<u8> {
    let mut bytes = Vec::new();
    let mut end = [b' '; 80];
    end[..3].copy_from_slice(b"END");
    for (k, v) in [
        ("SIMPLE", header::fmt_logical(true)),
        ("BITPIX", header::fmt_integer(8)),
        ("NAXIS", header::fmt_integer(0)),
    ] {
        bytes.extend_from_slice(&header::format_card(k, &v, ""));
    }
    bytes.extend_from_slice(&end);
    bytes.resize(2880, b' ');
    for (k, v) in cards {
        bytes.extend_from_slice(&header::format_card(k, v, ""));
    }
    bytes.extend_from_slice(&end);
    bytes.resize(2 * 2880, b' ');
    bytes
}

#[test]
fn huge_counts_are_errors_not_overflows() {
    let int = header::fmt_integer;
    for (xtension, naxis1, gcount) in [
        ("IMAGE", 100, i64::MAX),
        ("BINTABLE", 100, i64::MAX),
        ("IMAGE", i64::MAX, 2),
        ("BINTABLE", i64::MAX / 2, 1),
    ] {
        let bytes = with_extension(&[
            ("XTENSION", header::fmt_text(xtension)),
            ("BITPIX", int(16)),
            ("NAXIS", int(2)),
            ("NAXIS1", int(naxis1)),
            ("NAXIS2", int(4)),
            ("PCOUNT", int(0)),
            ("GCOUNT", int(gcount)),
        ]);
        let m = decode_fits(&bytes).unwrap_err().to_string();
        assert!(
            m.contains("damaged") || m.contains("truncated") || m.contains("no image"),
            "{xtension} {naxis1} {gcount}: {m}"
        );
    }
    let bytes = with_extension(&[
        ("XTENSION", header::fmt_text("IMAGE")),
        ("BITPIX", int(16)),
        ("NAXIS", int(2)),
        ("NAXIS1", int(2)),
        ("NAXIS2", int(2)),
        ("GCOUNT", int(0)),
    ]);
    let m = decode_fits(&bytes).unwrap_err().to_string();
    assert!(m.contains("GCOUNT") && m.contains("1 or more"), "{m}");
}

#[test]
fn impossible_dates_are_refused_on_write_and_read() {
    for bad in [
        "2026-13-01",
        "2026-00-10",
        "2026-02-29",
        "2100-02-29",
        "2026-04-31",
        "2026-01-00",
        "2026-01-01T24:00:00",
        "2026-01-01T12:60:00",
        "2026-01-01T12:00:61",
        "2026-01-01T12:00:00.",
        "2026-01-01T1",
        "2026-1-01",
    ] {
        let e = validate_date_obs(bad).unwrap_err().to_string();
        assert!(e.contains("DATE-OBS"), "{bad}: {e}");
        let mut img = sample();
        img.meta.date_obs = Some(bad.into());
        assert!(
            encode_fits(&img, FitsFormat::UInt16).is_err(),
            "{bad} written"
        );
    }
    for good in [
        "2000-02-29",
        "2024-02-29",
        "2016-12-31T23:59:60",
        "2026-06-30T00:00:00.5",
    ] {
        assert!(validate_date_obs(good).is_ok(), "{good}");
    }
    // A file written by another program with an impossible date is refused on read.
    let good = encode_fits(&sample(), FitsFormat::UInt16).unwrap();
    let mut bytes = good.clone();
    let at = good
        .chunks(80)
        .position(|c| c.starts_with(b"DATE-OBS"))
        .unwrap();
    bytes[at * 80..(at + 1) * 80].copy_from_slice(&header::format_card(
        "DATE-OBS",
        &header::fmt_text("2031-02-30"),
        "",
    ));
    let m = decode_fits(&bytes).unwrap_err().to_string();
    assert!(m.contains("DATE-OBS") && m.contains("day 30"), "{m}");
}
