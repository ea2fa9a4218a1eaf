//! KITTI `label_2` text: 15 whitespace-separated columns per object (16 with a score for predictions).
//! Parsing names file:line:column on every error; writing is atomic and round-trips exactly.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Point3, Vector3};

use crate::{CameraBox, Class, IoError, Object};

/// Parses the text of a label file. `path` is only used in error messages. Empty text is a valid empty frame.
/// Blank lines are skipped; class names are kept verbatim.
///
/// # Errors
/// [`IoError::Columns`] for a line with other than 15 or 16 columns, [`IoError::Number`] for a field that is not a
/// finite number (or, for occlusion, not an integer), and for a negative size (h, w or l) of any class but
/// `DontCare`, whose 3D fields are KITTI's `-1` placeholders.
pub fn parse_labels(text: &str, path: &Path) -> Result<Vec<Object>, IoError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        out.push(parse_label_line(line, i + 1, path)?);
    }
    Ok(out)
}

/// Splits a line into (1-based character column, field), in one pass.
pub(crate) fn fields_with_columns(line: &str) -> Vec<(usize, &str)> {
    let mut out = Vec::with_capacity(16);
    let mut start: Option<(usize, usize)> = None;
    for (col0, (i, c)) in line.char_indices().enumerate() {
        if c.is_whitespace() {
            if let Some((s, col)) = start.take() {
                out.push((col, &line[s..i]));
            }
        } else if start.is_none() {
            start = Some((i, col0 + 1));
        }
    }
    if let Some((s, col)) = start {
        out.push((col, &line[s..]));
    }
    out
}

pub(crate) fn parse_f64(field: (usize, &str), line: usize, path: &Path) -> Result<f64, IoError> {
    match field.1.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(IoError::Number {
            path: path.to_path_buf(),
            line,
            column: field.0,
            text: field.1.to_string(),
            msg: "expected a finite number".to_string(),
        }),
    }
}

/// Parses one label line (1-based `line` for errors).
///
/// # Errors
/// As [`parse_labels`].
pub fn parse_label_line(text: &str, line: usize, path: &Path) -> Result<Object, IoError> {
    let f = fields_with_columns(text);
    if f.len() != 15 && f.len() != 16 {
        return Err(IoError::Columns {
            path: path.to_path_buf(),
            line,
            expected: "15 or 16".to_string(),
            found: f.len(),
        });
    }
    let num = |i: usize| parse_f64(f[i], line, path);
    let truncation = num(1)?;
    let occ = num(2)?;
    // Occlusion is an integer state; some writers print it as "0.00", which we accept when it is integral.
    if occ.fract() != 0.0 || occ.abs() > 1e6 {
        return Err(IoError::Number {
            path: path.to_path_buf(),
            line,
            column: f[2].0,
            text: f[2].1.to_string(),
            msg: "expected an integer occlusion state".to_string(),
        });
    }
    #[allow(clippy::cast_possible_truncation)]
    let occlusion = occ as i32;
    let alpha = num(3)?;
    let bbox2d = [num(4)?, num(5)?, num(6)?, num(7)?];
    let dims_hwl = Vector3::new(num(8)?, num(9)?, num(10)?);
    let class_name = f[0].1;
    if let Some(k) = (0..3).find(|&k| dims_hwl[k] < 0.0)
        && Class::from_name(class_name) != Class::DontCare
    {
        return Err(IoError::Number {
            path: path.to_path_buf(),
            line,
            column: f[8 + k].0,
            text: f[8 + k].1.to_string(),
            msg: format!(
                "expected a non-negative {} (only DontCare has -1 placeholders)",
                ["height", "width", "length"][k]
            ),
        });
    }
    let location = Point3::new(num(11)?, num(12)?, num(13)?);
    let rotation_y = num(14)?;
    let score = if f.len() == 16 { Some(num(15)?) } else { None };
    Ok(Object {
        class_name: class_name.to_string(),
        truncation,
        occlusion,
        alpha,
        bbox2d,
        camera_box: CameraBox { location, dims_hwl, rotation_y },
        box3: None,
        score,
    })
}

/// Reads and parses a label file. Objects have `box3 == None`; [`crate::Object::attach_rig`] fills it.
///
/// # Errors
/// [`IoError::Missing`] / [`IoError::Os`] when the file cannot be read, else as [`parse_labels`].
pub fn read_label_file(path: &Path) -> Result<Vec<Object>, IoError> {
    let text = crate::error::read_text(path)?;
    parse_labels(&text, path)
}

/// Formats one label line (no newline). Numbers use Rust's shortest round-trip form, so parsing the line gives
/// back the same `f64`s; a score, when present, adds the 16th column.
///
/// # Errors
/// [`IoError::Unwritable`] for a class name with whitespace or empty, a non-finite number, or a negative size of
/// any class but `DontCare` (`path` names the file being written).
pub fn format_label_line(o: &Object, path: &Path) -> Result<String, IoError> {
    if o.class_name.is_empty() || o.class_name.chars().any(char::is_whitespace) {
        return Err(IoError::Unwritable {
            path: path.to_path_buf(),
            msg: format!("class name {:?} is empty or has whitespace", o.class_name),
        });
    }
    let c = &o.camera_box;
    if c.dims_hwl.iter().any(|v| *v < 0.0) && o.class() != Class::DontCare {
        return Err(IoError::Unwritable {
            path: path.to_path_buf(),
            msg: format!("negative size (h, w, l) {:?} of a {} object", c.dims_hwl.as_slice(), o.class_name),
        });
    }
    let mut nums = vec![o.truncation];
    nums.push(o.alpha);
    nums.extend_from_slice(&o.bbox2d);
    nums.extend_from_slice(&[c.dims_hwl.x, c.dims_hwl.y, c.dims_hwl.z]);
    nums.extend_from_slice(&[c.location.x, c.location.y, c.location.z, c.rotation_y]);
    nums.extend(o.score);
    if let Some(bad) = nums.iter().find(|v| !v.is_finite()) {
        return Err(IoError::Unwritable {
            path: path.to_path_buf(),
            msg: format!("non-finite value {bad} in a {} label", o.class_name),
        });
    }
    let mut s = String::with_capacity(128);
    let _ = write!(s, "{} {} {}", o.class_name, o.truncation, o.occlusion);
    for v in &nums[1..] {
        let _ = write!(s, " {v}");
    }
    Ok(s)
}

/// Formats a whole label file (one line per object, each ending in `\n`).
///
/// # Errors
/// As [`format_label_line`].
pub fn format_labels(objects: &[Object], path: &Path) -> Result<String, IoError> {
    let mut s = String::with_capacity(objects.len() * 100);
    for o in objects {
        s.push_str(&format_label_line(o, path)?);
        s.push('\n');
    }
    Ok(s)
}

/// Writes a label file atomically.
///
/// # Errors
/// As [`format_labels`], plus [`IoError::Os`] from the write.
pub fn write_label_file(path: &Path, objects: &[Object]) -> Result<(), IoError> {
    let text = format_labels(objects, path)?;
    crate::write_atomic(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[track_caller]
    fn check_err(text: &str, want: &str) {
        let e = parse_labels(text, Path::new("x.txt")).unwrap_err().to_string();
        assert_eq!(e, want);
    }

    #[test]
    fn parses_kitti_line() {
        let o = parse_labels(
            "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57\n",
            Path::new("x"),
        )
        .unwrap();
        assert_eq!(o.len(), 1);
        assert_eq!(o[0].class_name, "Car");
        assert_eq!(o[0].camera_box.dims_hwl, Vector3::new(1.67, 1.87, 3.69));
        assert_eq!(o[0].camera_box.location, Point3::new(-16.53, 2.39, 58.49));
        assert_eq!(o[0].score, None);
    }

    #[test]
    fn errors_name_line_and_column() {
        check_err("Car 0 0 0 0 0 0 0 0 0 0 0 0 0\n", "x.txt:1: expected 15 or 16 columns, found 14");
        check_err("\nCar 0 0 0 0 0 x 0 0 0 0 0 0 0 0\n", "x.txt:2:15: expected a finite number: \"x\"");
        check_err("Car 0 0.5 0 0 0 0 0 0 0 0 0 0 0 0\n", "x.txt:1:7: expected an integer occlusion state: \"0.5\"");
        check_err("Car 0 0 nan 0 0 0 0 0 0 0 0 0 0 0\n", "x.txt:1:9: expected a finite number: \"nan\"");
    }

    #[test]
    fn empty_and_unknown_class() {
        assert!(parse_labels("", Path::new("x")).unwrap().is_empty());
        assert!(parse_labels("\n  \n", Path::new("x")).unwrap().is_empty());
        let o = parse_labels("Sign 0 0 0 1 2 3 4 1 1 1 0 0 5 0 0.9", Path::new("x")).unwrap();
        assert_eq!(o[0].class_name, "Sign");
        assert_eq!(o[0].class(), crate::Class::Other);
        assert_eq!(o[0].score, Some(0.9));
    }

    #[test]
    fn write_round_trip_exact() {
        let text = "Car 0.1 1 -1.2345678901234 1 2 3 4 1.5 1.6 3.9 -3.3 1.7 12.65 -1.57 0.25\nDontCare -1 -1 -10 1 2 3 4 -1 -1 -1 -1000 -1000 -1000 -10\n";
        let a = parse_labels(text, Path::new("x")).unwrap();
        let b = parse_labels(&format_labels(&a, Path::new("x")).unwrap(), Path::new("x")).unwrap();
        assert_eq!(a, b);
        let mut bad = a[0].clone();
        bad.alpha = f64::NAN;
        assert!(format_label_line(&bad, Path::new("x")).is_err());
    }

    #[test]
    fn negative_size_is_an_error_except_for_dont_care() {
        check_err(
            "Car 0 0 0 1 2 3 4 1.5 -1.6 3.9 1 1 10 0\n",
            "x.txt:1:23: expected a non-negative width (only DontCare has -1 placeholders): \"-1.6\"",
        );
        // a prediction (16 columns) likewise
        check_err(
            "Car -1 -1 0 1 2 3 4 1.5 1.6 -0.1 1 1 10 0 0.9\n",
            "x.txt:1:29: expected a non-negative length (only DontCare has -1 placeholders): \"-0.1\"",
        );
        let dc = parse_labels("DontCare -1 -1 -10 1 2 3 4 -1 -1 -1 -1000 -1000 -1000 -10\n", Path::new("x")).unwrap();
        assert_eq!(dc[0].camera_box.dims_hwl, Vector3::new(-1.0, -1.0, -1.0));
        // and it cannot be written
        let mut o = parse_labels("Car 0 0 0 1 2 3 4 1.5 1.6 3.9 1 1 10 0\n", Path::new("x")).unwrap().remove(0);
        o.camera_box.dims_hwl.x = -1.5;
        let e = format_label_line(&o, Path::new("out.txt")).unwrap_err();
        assert!(matches!(e, IoError::Unwritable { .. }) && e.to_string().starts_with("out.txt: "), "{e}");
        assert!(format_label_line(&dc[0], Path::new("out.txt")).is_ok());
    }
}
