//! Windows exported by `mqnav windows` (a folder of `inputs.npy` and `windows.jsonl`), read
//! back: the windows a model was fitted on, for the statistics that must describe those very
//! windows (`mqnav ood-stats --windows`: a vehicle's own flights, tlog windows included, whose
//! recordings are not a dataset folder).

use super::{io_err, DatasetError};
use crate::mqn::window::WINDOW;
use std::path::Path;

/// One exported window: where it comes from and its raw input (FRD, SI, channel-major).
#[derive(Debug, Clone)]
pub struct ExportedWindow {
    pub dataset: String,
    pub path: String,
    pub session: Option<String>,
    pub imu: u32,
    pub input: [[f32; WINDOW]; 6],
}

impl ExportedWindow {
    /// The flight as a fitted model's metadata names it (`training.flights`): `dataset/path`.
    pub fn flight(&self) -> String {
        format!("{}/{}", self.dataset, self.path)
    }
}

#[derive(serde::Deserialize)]
struct Row {
    dataset: String,
    path: String,
    #[serde(default)]
    session: Option<String>,
    imu: u32,
}

/// Read a folder written by `mqnav windows`. Its two files must agree row for row; a missing,
/// truncated or differently shaped file is an error naming it.
pub fn read_dir(dir: &Path) -> Result<Vec<ExportedWindow>, DatasetError> {
    let fmt = |file: &Path, msg: String| DatasetError::Format {
        file: file.to_path_buf(),
        msg,
    };
    let inputs = dir.join("inputs.npy");
    let f = std::fs::File::open(&inputs).map_err(|e| io_err(&inputs, e))?;
    let len = f.metadata().map_err(|e| io_err(&inputs, e))?.len();
    let npy = npyz::NpyFile::new(std::io::BufReader::with_capacity(1 << 16, f))
        .map_err(|e| fmt(&inputs, format!("not a readable .npy file: {e}")))?;
    let shape = npy.shape().to_vec();
    let per = 6 * WINDOW;
    if shape.len() != 3 || shape[1] != 6 || shape[2] != WINDOW as u64 {
        return Err(fmt(
            &inputs,
            format!("shape {shape:?}; expected (windows, 6, {WINDOW})"),
        ));
    }
    if npy.strides().to_vec() != vec![per as u64, WINDOW as u64, 1] {
        return Err(fmt(&inputs, "not in C order".into()));
    }
    // The header's shape must fit in the file (f4: 4 bytes a value) before anything is allocated.
    if shape[0] > len / (4 * per as u64) {
        return Err(fmt(
            &inputs,
            format!(
                "header says {} windows; the file is only {len} bytes",
                shape[0]
            ),
        ));
    }
    let n = shape[0] as usize;
    let data: Vec<f32> = npy
        .into_vec::<f32>()
        .map_err(|e| fmt(&inputs, format!("cannot read the windows as f4: {e}")))?;
    if data.len() != n * per {
        return Err(fmt(
            &inputs,
            format!("{} values for shape {shape:?}", data.len()),
        ));
    }
    let meta = dir.join("windows.jsonl");
    let text = std::fs::read_to_string(&meta).map_err(|e| io_err(&meta, e))?;
    let rows: Vec<Row> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| fmt(&meta, format!("line {}: {e}", i + 1)))
        })
        .collect::<Result<_, _>>()?;
    if rows.len() != n {
        return Err(fmt(
            &meta,
            format!(
                "{} rows for the {n} windows of {}",
                rows.len(),
                inputs.display()
            ),
        ));
    }
    Ok(rows
        .into_iter()
        .zip(data.chunks_exact(per))
        .map(|(r, values)| {
            let mut input = [[0f32; WINDOW]; 6];
            for (ch, src) in input.iter_mut().zip(values.chunks_exact(WINDOW)) {
                ch.copy_from_slice(src);
            }
            ExportedWindow {
                dataset: r.dataset,
                path: r.path,
                session: r.session,
                imu: r.imu,
                input,
            }
        })
        .collect())
}
