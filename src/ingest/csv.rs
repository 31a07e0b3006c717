//! Recordings as CSV: a header naming `time_s` and the signal with its unit (e.g.
//! `aortic_pressure_mmHg`), one sample per row. Empty cells are gaps (NaN). Errors name
//! the row (1 is the header).

use super::cycles::Recording;

/// A CSV that cannot be read, with the row at fault.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("row {row}: {message}")]
pub struct CsvError {
    /// 1-based row number (the header is row 1).
    pub row: usize,
    /// What is wrong.
    pub message: String,
}

/// Read `time_s` and the column `signal` (or, when `None`, the only other column, or the
/// first whose name does not start with `time`).
pub fn read_recording(text: &str, signal: Option<&str>) -> Result<(Recording, String), CsvError> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines.next().ok_or(CsvError {
        row: 1,
        message: "empty file".into(),
    })?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let err = |row: usize, message: String| CsvError { row, message };
    let time = names
        .iter()
        .position(|n| *n == "time_s")
        .ok_or_else(|| err(1, format!("no `time_s` column in the header ({header})")))?;
    let column = match signal {
        Some(s) => names
            .iter()
            .position(|n| *n == s)
            .ok_or_else(|| err(1, format!("no `{s}` column in the header ({header})")))?,
        None => names
            .iter()
            .enumerate()
            .find(|(i, n)| *i != time && !n.starts_with("time"))
            .map(|(i, _)| i)
            .ok_or_else(|| err(1, "no signal column besides the times".into()))?,
    };
    let (mut t, mut values) = (Vec::new(), Vec::new());
    for (i, line) in lines {
        let row = i + 1;
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let cell = |k: usize| cells.get(k).copied().unwrap_or("");
        let time_value: f64 = cell(time)
            .parse()
            .map_err(|_| err(row, format!("time `{}` is not a number", cell(time))))?;
        if !time_value.is_finite() {
            return Err(err(row, "time must be finite".into()));
        }
        if let Some(&last) = t.last()
            && time_value <= last
        {
            return Err(err(
                row,
                format!("time {time_value} does not increase (previous {last})"),
            ));
        }
        let v = match cell(column) {
            "" | "NaN" | "nan" => f64::NAN,
            s => s
                .parse()
                .map_err(|_| err(row, format!("`{s}` in `{}` is not a number", names[column])))?,
        };
        t.push(time_value);
        values.push(v);
    }
    if t.len() < 3 {
        return Err(err(
            1,
            format!("{} samples; a recording needs many more", t.len()),
        ));
    }
    Ok((Recording { t, values }, names[column].to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_times_and_the_signal_with_gaps() {
        let (r, name) = read_recording("time_s,p_mmHg\n0,80\n0.01,\n0.02,82\n", None).unwrap();
        assert_eq!(name, "p_mmHg");
        assert_eq!(r.t, vec![0.0, 0.01, 0.02]);
        assert!(r.values[1].is_nan());
    }

    #[test]
    fn errors_name_the_row() {
        let e = read_recording("time_s,p\n0,80\n0.01,abc\n0.02,82\n", None).unwrap_err();
        assert_eq!(e.row, 3);
        let e = read_recording("time_s,p\n0,80\n0.0,81\n0.02,82\n", None).unwrap_err();
        assert_eq!(e.row, 3);
        assert!(e.message.contains("does not increase"));
        let e = read_recording("t,p\n0,80\n", None).unwrap_err();
        assert_eq!(e.row, 1);
    }
}
