//! FITS reading and writing of FVC images (FITS Standard 4.0).
//!
//! Written files are a single primary HDU: `BITPIX = 16` with `BZERO = 32768` (the standard's
//! convention for unsigned 16-bit data, section 5.3) or `BITPIX = -32` (IEEE big-endian
//! float), the mandatory keywords in their mandatory order, and `EXPTIME`, `GAIN`, `RDNOISE`,
//! `SATURATE`, `PEDESTAL`, `DATE-OBS`, `PIXSCALE`, `INSTRUME`, `BUNIT`, `ORIGIN`. Header and
//! data are padded to 2880-byte blocks (spaces and zeros).
//!
//! The reader accepts the image in the primary HDU or, when the primary HDU is empty, in the
//! first `IMAGE` extension (as many camera systems write); `BITPIX` 8, 16, 32, 64, -32 and -64;
//! `BSCALE`/`BZERO`; `BLANK` (read as NaN); a 3-D HDU of one plane. Anything else (tables only,
//! tile-compressed images, cubes, truncated data, a non-FITS file) is an error naming the
//! problem.

mod header;

use std::path::Path;

use crate::error::{FitsError, MetrologyError};
use crate::image::{Image, ImageMeta};
use header::{
    BLOCK, CARD, Header, fmt_integer, fmt_logical, fmt_real, fmt_text, format_card, parse_header,
};

/// How pixel values are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FitsFormat {
    /// Unsigned 16-bit integers (`BITPIX = 16`, `BZERO = 32768`): what a camera's ADC gives.
    #[default]
    UInt16,
    /// 32-bit IEEE floats (`BITPIX = -32`), for processed images.
    Float32,
}

/// Keywords the writer produces from [`ImageMeta`] or the structure; never copied from `extra`.
const RESERVED: &[&str] = &[
    "SIMPLE", "BITPIX", "NAXIS", "NAXIS1", "NAXIS2", "NAXIS3", "EXTEND", "BZERO", "BSCALE",
    "BLANK", "BUNIT", "EXPTIME", "GAIN", "RDNOISE", "SATURATE", "PEDESTAL", "DATE-OBS", "PIXSCALE",
    "INSTRUME", "ORIGIN", "END", "XTENSION", "PCOUNT", "GCOUNT",
];

/// A number formatted as a FITS fixed-format real value (for [`ImageMeta::extra`]).
pub fn real_value(v: f64) -> String {
    header::fmt_real(v)
}

/// A boolean formatted as a FITS logical value (for [`ImageMeta::extra`]).
pub fn logical_value(b: bool) -> String {
    header::fmt_logical(b)
}

/// Check a `DATE-OBS` value: `YYYY-MM-DD` or `YYYY-MM-DDThh:mm:ss[.s...]` (FITS 4.0 section
/// 9.1.1, ISO 8601, UTC), and that it names a real instant: month 1-12, a day that month has
/// (Gregorian leap years), hour 0-23, minute 0-59, second 0-60 (60 only for a leap second).
pub fn validate_date_obs(s: &str) -> Result<(), MetrologyError> {
    date_obs_problem(s).map_or(Ok(()), |why| {
        Err(MetrologyError::Fits(FitsError::BadValue {
            keyword: "DATE-OBS".into(),
            value: s.to_string(),
            message: why,
        }))
    })
}

/// What is wrong with a `DATE-OBS` value, if anything.
fn date_obs_problem(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let field = |r: std::ops::Range<usize>| -> Option<u32> {
        let d = b.get(r)?;
        if d.iter().all(u8::is_ascii_digit) {
            std::str::from_utf8(d).ok()?.parse().ok()
        } else {
            None
        }
    };
    let shape = "expected ISO 8601 'YYYY-MM-DD' or 'YYYY-MM-DDThh:mm:ss[.sss]' (UTC)";
    let separators = b.len() >= 10 && b[4] == b'-' && b[7] == b'-';
    let (Some(year), Some(month), Some(day)) = (field(0..4), field(5..7), field(8..10)) else {
        return Some(shape.into());
    };
    if !separators {
        return Some(shape.into());
    }
    let time = if b.len() == 10 {
        None
    } else {
        let fraction_ok = b.len() == 19
            || (b.len() > 20 && b[19] == b'.' && b[20..].iter().all(u8::is_ascii_digit));
        let shaped =
            b.len() >= 19 && b[10] == b'T' && b[13] == b':' && b[16] == b':' && fraction_ok;
        match (shaped, field(11..13), field(14..16), field(17..19)) {
            (true, Some(h), Some(m), Some(sec)) => Some((h, m, sec)),
            _ => return Some(shape.into()),
        }
    };
    let leap = (year % 4 == 0 && year % 100 != 0) || year % 400 == 0;
    let days = match month {
        1 | 3 | 5 | 7 | 8 | 10 | 12 => 31,
        4 | 6 | 9 | 11 => 30,
        2 if leap => 29,
        2 => 28,
        _ => return Some(format!("month {month} does not exist (1-12)")),
    };
    if day == 0 || day > days {
        return Some(format!(
            "day {day} does not exist in {year}-{month:02} (1-{days})"
        ));
    }
    match time {
        Some((h, _, _)) if h > 23 => Some(format!("hour {h} does not exist (0-23)")),
        Some((_, m, _)) if m > 59 => Some(format!("minute {m} does not exist (0-59)")),
        Some((_, _, sec)) if sec > 60 => Some(format!("second {sec} does not exist (0-60)")),
        _ => None,
    }
}

/// Encode an image as FITS bytes.
pub fn encode_fits(image: &Image, format: FitsFormat) -> Result<Vec<u8>, MetrologyError> {
    let mut cards: Vec<[u8; CARD]> = Vec::new();
    let mut push = |k: &str, v: String, c: &str| cards.push(format_card(k, &v, c));
    push("SIMPLE", fmt_logical(true), "conforms to FITS standard 4.0");
    let bitpix = match format {
        FitsFormat::UInt16 => 16,
        FitsFormat::Float32 => -32,
    };
    push("BITPIX", fmt_integer(bitpix), "bits per pixel");
    push("NAXIS", fmt_integer(2), "number of axes");
    push("NAXIS1", fmt_integer(image.width() as i64), "columns (x)");
    push("NAXIS2", fmt_integer(image.height() as i64), "rows (y)");
    if format == FitsFormat::UInt16 {
        push(
            "BZERO",
            fmt_real(32768.0),
            "unsigned 16-bit data: physical = raw + 32768",
        );
        push("BSCALE", fmt_real(1.0), "");
    }
    push("BUNIT", fmt_text("adu"), "pixel values in ADU");
    let m = &image.meta;
    let mut real = |k: &str, v: Option<f64>, c: &str| {
        if let Some(v) = v.filter(|v| v.is_finite()) {
            push(k, fmt_real(v), c);
        }
    };
    real("EXPTIME", m.exposure_s, "[s] exposure time");
    real("GAIN", m.gain_e_per_adu, "[e-/ADU] detector gain");
    real("RDNOISE", m.read_noise_e, "[e-] read noise");
    real("SATURATE", m.saturation_adu, "[ADU] saturation level");
    real("PEDESTAL", m.bias_adu, "[ADU] bias level");
    real(
        "PIXSCALE",
        m.pixel_scale_mm,
        "[mm/px] nominal focal-plane scale",
    );
    if let Some(d) = &m.date_obs {
        validate_date_obs(d)?;
        cards.push(format_card(
            "DATE-OBS",
            &fmt_text(d),
            "UTC start of exposure",
        ));
    }
    if let Some(i) = &m.instrument {
        cards.push(format_card("INSTRUME", &fmt_text(i), ""));
    }
    cards.push(format_card(
        "ORIGIN",
        &fmt_text("Tessera"),
        "software that wrote this file",
    ));
    for (k, v, c) in &m.extra {
        let ok_key = !k.is_empty()
            && k.len() <= 8
            && k.bytes()
                .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'-' || b == b'_');
        if ok_key && !RESERVED.contains(&k.as_str()) && v.len() <= 70 {
            cards.push(format_card(k, v, c));
        }
    }
    cards.push(format_card("END", "", ""));
    // END has no value indicator: blank columns 9-80.
    if let Some(last) = cards.last_mut() {
        *last = [b' '; CARD];
        last[..3].copy_from_slice(b"END");
    }
    let header_len = (cards.len() * CARD).div_ceil(BLOCK) * BLOCK;
    let bytes_per = if format == FitsFormat::UInt16 { 2 } else { 4 };
    let data_len = (image.data().len() * bytes_per).div_ceil(BLOCK) * BLOCK;
    let mut out = Vec::with_capacity(header_len + data_len);
    for c in &cards {
        out.extend_from_slice(c);
    }
    out.resize(header_len, b' ');
    match format {
        FitsFormat::UInt16 => encode_u16(image, &mut out)?,
        FitsFormat::Float32 => {
            for v in image.data() {
                out.extend_from_slice(&v.to_be_bytes());
            }
        }
    }
    out.resize(header_len + data_len, 0);
    Ok(out)
}

fn encode_u16(image: &Image, out: &mut Vec<u8>) -> Result<(), MetrologyError> {
    for (k, &v) in image.data().iter().enumerate() {
        if !(v.is_finite() && (-0.5..=65535.5).contains(&v)) {
            return Err(MetrologyError::Fits(FitsError::NotRepresentable {
                format: "unsigned 16-bit integers",
                message: format!(
                    "pixel ({}, {}) = {v} is outside 0..=65535 or not finite; write it as 32-bit float",
                    k % image.width(),
                    k / image.width()
                ),
            }));
        }
        let raw = (v.round() as i32 - 32768) as i16;
        out.extend_from_slice(&raw.to_be_bytes());
    }
    Ok(())
}

/// Write an image to a FITS file.
pub fn write_fits(path: &Path, image: &Image, format: FitsFormat) -> Result<(), MetrologyError> {
    let bytes = encode_fits(image, format)?;
    std::fs::write(path, bytes).map_err(|source| {
        MetrologyError::Fits(FitsError::Io {
            path: path.to_path_buf(),
            source,
        })
    })
}

/// Read an image from a FITS file.
pub fn read_fits(path: &Path) -> Result<Image, MetrologyError> {
    let bytes = std::fs::read(path).map_err(|source| {
        MetrologyError::Fits(FitsError::Io {
            path: path.to_path_buf(),
            source,
        })
    })?;
    decode_fits(&bytes)
}

/// Decode FITS bytes into an image.
pub fn decode_fits(bytes: &[u8]) -> Result<Image, MetrologyError> {
    Ok(decode(bytes)?)
}

fn decode(bytes: &[u8]) -> Result<Image, FitsError> {
    if !bytes.starts_with(b"SIMPLE  =") {
        let shown: String = bytes
            .iter()
            .take(16)
            .map(|&b| {
                if (0x20..0x7f).contains(&b) {
                    b as char
                } else {
                    '.'
                }
            })
            .collect();
        return Err(FitsError::NotFits(format!(
            "a FITS file starts with 'SIMPLE  =', this one starts with '{shown}' ({} bytes)",
            bytes.len()
        )));
    }
    let primary = parse_header(bytes, 0)?;
    if primary.logical("SIMPLE") != Some(true) {
        return Err(FitsError::Unsupported(
            "SIMPLE = F: the file declares it does not conform to the FITS standard".into(),
        ));
    }
    let mut hdu = primary;
    let mut index = 0;
    loop {
        let dims = axes(&hdu)?;
        let bitpix = hdu.required_integer("BITPIX")?;
        let data_bytes = data_size(&hdu, bitpix, &dims)?;
        let is_image = index == 0 || hdu.text("XTENSION").as_deref() == Some("IMAGE");
        if is_image && !dims.is_empty() && dims.iter().all(|&d| d > 0) {
            return image_from_hdu(bytes, &hdu, bitpix, &dims, data_bytes);
        }
        if hdu.logical("ZIMAGE") == Some(true) {
            return Err(FitsError::Unsupported(
                "the image is tile-compressed (fpack, ZIMAGE = T); decompress it with funpack first".into(),
            ));
        }
        let next = data_bytes
            .div_ceil(BLOCK)
            .checked_mul(BLOCK)
            .and_then(|d| d.checked_add(hdu.end_offset))
            .unwrap_or(usize::MAX);
        if next >= bytes.len() {
            return Err(FitsError::Unsupported(format!(
                "no image found: the primary HDU is empty and none of the {index} extension(s) is a non-empty IMAGE"
            )));
        }
        if !bytes[next..].starts_with(b"XTENSION=") {
            return Err(FitsError::NotFits(format!(
                "expected an extension header (XTENSION=) at byte {next}; the file is damaged or has trailing junk"
            )));
        }
        hdu = parse_header(bytes, next)?;
        index += 1;
    }
}

fn axes(h: &Header) -> Result<Vec<usize>, FitsError> {
    let naxis = h.required_integer("NAXIS")?;
    if !(0..=999).contains(&naxis) {
        return Err(h.bad("NAXIS", "must be 0..=999"));
    }
    const NAMES: [&str; 3] = ["NAXIS1", "NAXIS2", "NAXIS3"];
    let mut dims = Vec::new();
    for i in 1..=naxis as usize {
        let key = format!("NAXIS{i}");
        let n = h.integer(&key)?.ok_or(FitsError::MissingKeyword(
            NAMES.get(i - 1).copied().unwrap_or("NAXISn"),
        ))?;
        if n < 0 {
            return Err(h.bad(&key, "axis length must be >= 0"));
        }
        dims.push(n as usize);
    }
    Ok(dims)
}

fn data_size(h: &Header, bitpix: i64, dims: &[usize]) -> Result<usize, FitsError> {
    if ![8, 16, 32, 64, -32, -64].contains(&bitpix) {
        return Err(h.bad("BITPIX", "must be one of 8, 16, 32, 64, -32, -64"));
    }
    if dims.is_empty() {
        return Ok(0);
    }
    let count = |key: &str, default: i64, min: i64| -> Result<usize, FitsError> {
        let v = h.integer(key)?.unwrap_or(default);
        if v < min {
            return Err(h.bad(key, &format!("must be {min} or more")));
        }
        usize::try_from(v).map_err(|_| h.bad(key, "does not fit this machine's address space"))
    };
    let pcount = count("PCOUNT", 0, 0)?;
    let gcount = count("GCOUNT", 1, 1)?;
    let too_big = || {
        FitsError::Unsupported(format!(
            "the header announces a data unit of {dims:?} values x GCOUNT {gcount} + PCOUNT {pcount} \
             at {} bits each, more bytes than any file can hold; the header is damaged",
            bitpix.unsigned_abs()
        ))
    };
    let n = dims
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(too_big)?;
    n.checked_add(pcount)
        .and_then(|v| v.checked_mul(gcount))
        .and_then(|v| v.checked_mul(bitpix.unsigned_abs() as usize / 8))
        .ok_or_else(too_big)
}

fn image_from_hdu(
    bytes: &[u8],
    h: &Header,
    bitpix: i64,
    dims: &[usize],
    data_bytes: usize,
) -> Result<Image, FitsError> {
    let (w, ht) = match dims {
        [w, ht] => (*w, *ht),
        [w, ht, 1] => (*w, *ht),
        _ => {
            return Err(FitsError::Unsupported(format!(
                "the image has {} axes {:?}; an FVC image is 2-D",
                dims.len(),
                dims
            )));
        }
    };
    let start = h.end_offset;
    let available = bytes.len().saturating_sub(start);
    if available < data_bytes {
        return Err(FitsError::Truncated {
            expected: data_bytes,
            available,
        });
    }
    let raw = &bytes[start..start + data_bytes];
    let bscale = h.real("BSCALE")?.unwrap_or(1.0);
    let bzero = h.real("BZERO")?.unwrap_or(0.0);
    let blank = if bitpix > 0 {
        h.integer("BLANK")?
    } else {
        None
    };
    let n = w * ht;
    let phys = |v: f64| (bzero + bscale * v) as f32;
    let int = |v: i64| {
        if Some(v) == blank {
            f32::NAN
        } else {
            phys(v as f64)
        }
    };
    let data: Vec<f32> = match bitpix {
        8 => raw[..n].iter().map(|&b| int(i64::from(b))).collect(),
        16 => raw
            .chunks_exact(2)
            .take(n)
            .map(|c| int(i64::from(i16::from_be_bytes([c[0], c[1]]))))
            .collect(),
        32 => raw
            .chunks_exact(4)
            .take(n)
            .map(|c| int(i64::from(i32::from_be_bytes([c[0], c[1], c[2], c[3]]))))
            .collect(),
        64 => raw
            .chunks_exact(8)
            .take(n)
            .map(|c| {
                int(i64::from_be_bytes([
                    c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7],
                ]))
            })
            .collect(),
        -32 => raw
            .chunks_exact(4)
            .take(n)
            .map(|c| phys(f64::from(f32::from_be_bytes([c[0], c[1], c[2], c[3]]))))
            .collect(),
        _ => raw
            .chunks_exact(8)
            .take(n)
            .map(|c| {
                phys(f64::from_be_bytes([
                    c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7],
                ]))
            })
            .collect(),
    };
    let mut image =
        Image::from_data(w, ht, data).map_err(|e| FitsError::Unsupported(e.to_string()))?;
    image.meta = meta_from_header(h)?;
    Ok(image)
}

fn meta_from_header(h: &Header) -> Result<ImageMeta, FitsError> {
    let first = |keys: &[&str]| -> Result<Option<f64>, FitsError> {
        for k in keys {
            if let Some(v) = h.real(k)? {
                return Ok(Some(v));
            }
        }
        Ok(None)
    };
    let mut extra = Vec::new();
    for c in &h.cards {
        if !RESERVED.contains(&c.keyword.as_str()) && c.value.is_some() {
            extra.push((c.keyword.clone(), c.raw_value.clone(), c.comment.clone()));
        }
    }
    let date_obs = h.text("DATE-OBS");
    if let Some(d) = &date_obs
        && let Some(why) = date_obs_problem(d)
    {
        return Err(h.bad("DATE-OBS", &why));
    }
    Ok(ImageMeta {
        exposure_s: first(&["EXPTIME", "EXPOSURE"])?,
        gain_e_per_adu: first(&["GAIN", "EGAIN"])?,
        read_noise_e: first(&["RDNOISE", "READNOIS"])?,
        saturation_adu: first(&["SATURATE"])?,
        bias_adu: first(&["PEDESTAL"])?,
        date_obs,
        pixel_scale_mm: first(&["PIXSCALE"])?,
        instrument: h.text("INSTRUME"),
        extra,
    })
}

#[cfg(test)]
mod tests;
