//! `servod replay`: recorded frames in (CSV), the commands the loop would send out (CSV),
//! through the same [`Pipeline`] as the live loop, with time taken from `stamp_ns`.

use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::config::Config;
use crate::core::PointSet;
use crate::cycle::frame::Frame;
use crate::cycle::pipeline::{Command, Pipeline};

/// A refused frames file: which file, where, and why.
#[derive(Debug)]
pub struct CsvError {
    /// File.
    pub path: PathBuf,
    /// 1-based line (0 when the file could not be read at all).
    pub line: u64,
    /// 1-based column (field number), 0 when the whole line is concerned.
    pub column: usize,
    /// Reason.
    pub message: String,
}

impl fmt::Display for CsvError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}:{}:{}: {}",
            self.path.display(),
            self.line,
            self.column,
            self.message
        )
    }
}

impl std::error::Error for CsvError {}

/// Reads a FRAMES.csv (`seq,stamp_ns,u0,v0,...`) for a target of `points` points.
/// `nan` marks a point not seen; both coordinates of a point must be `nan` together.
pub fn read_frames(path: &Path, points: usize) -> Result<Vec<Frame>, CsvError> {
    let err = |line: u64, column: usize, message: String| CsvError {
        path: path.to_path_buf(),
        line,
        column,
        message,
    };
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| err(0, 0, e.to_string()))?;
    let expected = 2 + 2 * points;
    let header = rdr.headers().map_err(|e| err(1, 0, e.to_string()))?.clone();
    if header.len() != expected {
        return Err(err(
            1,
            0,
            format!(
                "header has {} columns, the configuration's {points} points need {expected}",
                header.len()
            ),
        ));
    }
    let mut want = vec!["seq".to_string(), "stamp_ns".to_string()];
    for i in 0..points {
        want.push(format!("u{i}"));
        want.push(format!("v{i}"));
    }
    for (c, (got, want)) in header.iter().zip(&want).enumerate() {
        if got != want {
            return Err(err(
                1,
                c + 1,
                format!("header column {} is `{got}`, expected `{want}`", c + 1),
            ));
        }
    }
    let mut frames = Vec::new();
    for rec in rdr.records() {
        let rec = rec.map_err(|e| err(e.position().map_or(0, |p| p.line()), 0, e.to_string()))?;
        let line = rec.position().map_or(0, |p| p.line());
        if rec.len() != expected {
            return Err(err(line, 0, format!("{} columns, expected {expected}", rec.len())));
        }
        let int = |c: usize| -> Result<u64, CsvError> {
            rec[c].parse::<u64>().map_err(|_| {
                err(
                    line,
                    c + 1,
                    format!("column `{}`: `{}` is not an unsigned integer", &header[c], &rec[c]),
                )
            })
        };
        let mut f = Frame {
            seq: int(0)?,
            stamp_ns: int(1)?,
            count: points,
            points: PointSet::default(),
        };
        f.points.len = points;
        for i in 0..points {
            let mut xy = [0.0; 2];
            for (k, v) in xy.iter_mut().enumerate() {
                let c = 2 + 2 * i + k;
                *v = rec[c].parse::<f64>().map_err(|_| {
                    err(
                        line,
                        c + 1,
                        format!("column `{}`: `{}` is not a number", &header[c], &rec[c]),
                    )
                })?;
            }
            match (xy[0].is_nan(), xy[1].is_nan()) {
                (false, false) => {
                    f.points.xy[i] = nalgebra::Vector2::new(xy[0], xy[1]);
                    f.points.valid |= 1 << i;
                }
                (true, true) => {}
                _ => {
                    return Err(err(
                        line,
                        3 + 2 * i,
                        format!("point {i} has one coordinate `nan`: both or neither"),
                    ))
                }
            }
        }
        frames.push(f);
    }
    Ok(frames)
}

/// Runs the frames through a fresh pipeline; one command per frame, at the frame's stamp.
///
/// The replay clock is the latest stamp seen so far (a recording has no other clock), so
/// the live loop's rules apply as they would have: a row whose stamp lies further back than
/// the frame timeout is `too_old`, a row with a repeated seq is refused, frozen points go
/// stale. Only the future-stamp rule cannot fire, as no row is ahead of this clock.
pub fn run(cfg: &Config, frames: &[Frame]) -> Vec<Command> {
    let mut p = Pipeline::new(cfg);
    let mut now = 0u64;
    frames
        .iter()
        .map(|f| {
            now = now.max(f.stamp_ns);
            p.tick(now, Some(f))
        })
        .collect()
}

/// Writes COMMANDS.csv: `seq,vx,vy,vz,wx,wy,wz,status`, shortest round-trip f64 formatting.
pub fn write_commands(out: &mut dyn Write, frames: &[Frame], commands: &[Command]) -> std::io::Result<()> {
    writeln!(out, "seq,vx,vy,vz,wx,wy,wz,status")?;
    for (f, c) in frames.iter().zip(commands) {
        write!(out, "{}", f.seq)?;
        for v in c.screw.iter() {
            write!(out, ",{v:?}")?;
        }
        writeln!(out, ",{}", c.status.as_str())?;
    }
    Ok(())
}
