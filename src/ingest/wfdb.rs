//! Recordings as WFDB records, PhysioNet's format (the format of MIMIC, the Pulse Wave
//! Database and most physiological archives; `docs/formats.md`): a text header (`.hea`)
//! naming each signal with its storage format, gain, baseline, units and file, and one
//! or more binary signal files (`.dat`) of interleaved frames. The header and the sample
//! decoding are the `wfdb` crate's (formats 8, 16, 24, 32, 61, 80, 160, 212, 310, 311);
//! this module picks one signal out of its file's frames, refuses what a single calibrated
//! cycle cannot come from (several segments, several samples per frame, gaps) and turns
//! the stored numbers into physical values in hemotwin's units.

use ::wfdb::Header;
use ::wfdb::signal::{FormatDecoder, INVALID_SAMPLE, get_decoder};

/// What a signal measures, which decides the units it may come in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quantity {
    /// Pressure, converted to mmHg.
    Pressure,
    /// Flow, converted to mL/s.
    Flow,
}

/// One signal of a record in physical units, sampled uniformly from t = 0.
#[derive(Clone, Debug, PartialEq)]
pub struct WfdbSignal {
    /// Values: pressure in mmHg, flow in mL/s.
    pub values: Vec<f64>,
    /// Sampling frequency from the header's record line, Hz.
    pub sampling_rate_hz: f64,
    /// The units the header gave, before conversion.
    pub stored_units: String,
}

/// Why a record cannot give the signal asked for; the message says what to change.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum WfdbError {
    /// The header does not parse.
    #[error("the header cannot be read: {0}")]
    Header(String),
    /// A multi-segment record (a header of segments, not signals).
    #[error(
        "multi-segment records are not supported: send the single-segment record (its own .hea and .dat) that holds the visit"
    )]
    MultiSegment,
    /// No signal of that description.
    #[error("no signal `{wanted}` in the header (it has {available})")]
    NoSuchSignal {
        /// The description asked for.
        wanted: String,
        /// The descriptions the header has, comma-separated.
        available: String,
    },
    /// The signal's file was not given.
    #[error("the signal file `{0}` named by the header is missing")]
    MissingFile(String),
    /// A layout this reader does not take.
    #[error("{0}")]
    Unsupported(String),
    /// The signal file is shorter than the header says, or does not decode.
    #[error("the signal file `{file}` is corrupt: {message}")]
    Corrupt {
        /// The file at fault.
        file: String,
        /// What is wrong.
        message: String,
    },
    /// A sample marked invalid (a gap in the recording).
    #[error("sample {0} is marked invalid (a gap); uploads cannot have gaps")]
    Gap(usize),
    /// Units this quantity cannot be converted from.
    #[error("units `{units}` are not a {quantity} (give {accepted})")]
    Units {
        /// The header's units.
        units: String,
        /// `pressure` or `flow`.
        quantity: &'static str,
        /// The units accepted.
        accepted: &'static str,
    },
}

/// The signal described `name` in the record of `header` (the `.hea` text), its samples
/// in the file that `file` returns for the name the header gives (a `.dat`'s bytes),
/// converted to hemotwin's units for `quantity`.
pub fn read_signal<'a>(
    header: &str,
    file: impl Fn(&str) -> Option<&'a [u8]>,
    name: &str,
    quantity: Quantity,
) -> Result<WfdbSignal, WfdbError> {
    let header = Header::from_reader(&mut header.as_bytes())
        .map_err(|e| WfdbError::Header(e.to_string()))?;
    let signals = header.signals().ok_or(WfdbError::MultiSegment)?;
    let index = signals
        .iter()
        .position(|s| s.description() == Some(name))
        .ok_or_else(|| WfdbError::NoSuchSignal {
            wanted: name.to_string(),
            available: signal_names(signals),
        })?;
    let info = &signals[index];
    // The signals stored in the same file, in header order, make up its frames.
    let same_file: Vec<usize> = (0..signals.len())
        .filter(|&k| signals[k].file_name() == info.file_name())
        .collect();
    if let Some(k) = same_file
        .iter()
        .find(|&&k| signals[k].samples_per_frame() != 1)
    {
        return Err(WfdbError::Unsupported(format!(
            "signal `{}` has {} samples per frame; records whose signals have different sampling rates are not supported",
            signals[*k].description().unwrap_or("?"),
            signals[*k].samples_per_frame()
        )));
    }
    if info.skew() != 0 {
        return Err(WfdbError::Unsupported(format!(
            "signal `{name}` has a skew of {} samples; records with skew are not supported",
            info.skew()
        )));
    }
    let bytes = file(info.file_name())
        .ok_or_else(|| WfdbError::MissingFile(info.file_name().to_string()))?;
    let column = same_file.iter().position(|&k| k == index).unwrap_or(0);
    let stored = column_samples(
        info,
        bytes,
        same_file.len(),
        column,
        header.metadata().num_samples,
    )?;
    let scale = unit_scale(info.units(), quantity)?;
    // A gain of 0 means "not stated": the format's default.
    let gain = Some(info.adc_gain())
        .filter(|g| *g != 0.0)
        .unwrap_or(::wfdb::SignalInfo::DEFAULT_ADC_GAIN);
    let baseline = f64::from(info.baseline());
    let values = stored
        .iter()
        .enumerate()
        .map(|(i, &s)| match s {
            INVALID_SAMPLE => Err(WfdbError::Gap(i)),
            s => Ok((f64::from(s) - baseline) / gain * scale),
        })
        .collect::<Result<Vec<f64>, WfdbError>>()?;
    Ok(WfdbSignal {
        values,
        sampling_rate_hz: header.metadata().sampling_frequency(),
        stored_units: info.units().to_string(),
    })
}

/// The signal files the record of `header` names, each once, in header order.
pub fn signal_files(header: &str) -> Result<Vec<String>, WfdbError> {
    let header = Header::from_reader(&mut header.as_bytes())
        .map_err(|e| WfdbError::Header(e.to_string()))?;
    let signals = header.signals().ok_or(WfdbError::MultiSegment)?;
    let mut files: Vec<String> = Vec::new();
    for s in signals {
        if !files.iter().any(|f| f == s.file_name()) {
            files.push(s.file_name().to_string());
        }
    }
    Ok(files)
}

/// The descriptions of `signals`, comma-separated (`?` for a signal without one).
fn signal_names(signals: &[::wfdb::SignalInfo]) -> String {
    signals
        .iter()
        .map(|s| s.description().unwrap_or("?"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The stored samples of column `column` of a file of `columns` interleaved signals
/// (`bytes`, from the signal's byte offset on), `frames` of them where the header
/// states how many.
fn column_samples(
    info: &::wfdb::SignalInfo,
    bytes: &[u8],
    columns: usize,
    column: usize,
    frames: Option<u64>,
) -> Result<Vec<i32>, WfdbError> {
    let corrupt = |message: String| WfdbError::Corrupt {
        file: info.file_name().to_string(),
        message,
    };
    let offset = usize::try_from(info.byte_offset()).unwrap_or(usize::MAX);
    let mut data = bytes
        .get(offset..)
        .ok_or_else(|| corrupt(format!("shorter than its byte offset {offset}")))?;
    let mut decoder: Box<dyn FormatDecoder> = get_decoder(info.format(), info.initial_value())
        .map_err(|e| WfdbError::Unsupported(e.to_string()))?;
    let mut all = Vec::new();
    let mut buffer = vec![0; 4096];
    loop {
        let n = decoder
            .decode_buf(&mut data, &mut buffer)
            .map_err(|e| corrupt(e.to_string()))?;
        if n == 0 {
            break;
        }
        all.extend_from_slice(&buffer[..n]);
    }
    let available = all.len() / columns;
    let frames = match frames {
        Some(stated) => {
            let stated = usize::try_from(stated).unwrap_or(usize::MAX);
            if available < stated {
                return Err(corrupt(format!(
                    "it holds {available} frames, the header says {stated}"
                )));
            }
            stated
        }
        None => available,
    };
    Ok((0..frames).map(|f| all[f * columns + column]).collect())
}

/// The factor from `units` to mmHg (pressure) or mL/s (flow).
fn unit_scale(units: &str, quantity: Quantity) -> Result<f64, WfdbError> {
    /// 1 kPa in mmHg (101.325 kPa = 760 mmHg).
    const MMHG_PER_KPA: f64 = 760.0 / 101.325;
    let scale = match (quantity, units.to_ascii_lowercase().as_str()) {
        (Quantity::Pressure, "mmhg") => Some(1.0),
        (Quantity::Pressure, "kpa") => Some(MMHG_PER_KPA),
        (Quantity::Flow, "ml/s") => Some(1.0),
        (Quantity::Flow, "l/s") => Some(1000.0),
        (Quantity::Flow, "ml/min") => Some(1.0 / 60.0),
        (Quantity::Flow, "l/min") => Some(1000.0 / 60.0),
        _ => None,
    };
    scale.ok_or_else(|| match quantity {
        Quantity::Pressure => WfdbError::Units {
            units: units.to_string(),
            quantity: "pressure",
            accepted: "mmHg or kPa",
        },
        Quantity::Flow => WfdbError::Units {
            units: units.to_string(),
            quantity: "flow",
            accepted: "mL/s, L/s, mL/min or L/min",
        },
    })
}
