//! `servod replay`: recorded frames in (CSV), and optionally the camera poses the robot
//! reported (CSV); the commands the loop would send out (CSV), through the same
//! [`Pipeline`] as the live loop, with time taken from the stamps.

use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::config::Config;
use crate::core::PointSet;
use crate::cycle::frame::Frame;
use crate::cycle::motion::{Body, RobotSample};
use crate::cycle::pipeline::{Command, Pipeline};

/// A refused CSV file: which file, where, and why.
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

/// One recorded frame and, when the recording has it, the time it reached servod.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recorded {
    /// The frame (its stamp is the capture).
    pub frame: Frame,
    /// When servod received it, ns on the same clock (column `received_ns`).
    pub received_ns: Option<u64>,
}

impl Recorded {
    /// When the frame is used: on receipt, else at its capture.
    pub fn used_ns(&self) -> u64 {
        self.received_ns.unwrap_or(self.frame.stamp_ns)
    }
}

/// The header of ROBOT.csv: one robot state a row, as on the robot-state service (camera
/// pose in the world, quaternion x, y, z, w; twist in the camera frame).
pub const ROBOT_HEADER: [&str; 15] = [
    "seq", "stamp_ns", "px", "py", "pz", "qx", "qy", "qz", "qw", "vx", "vy", "vz", "wx", "wy", "wz",
];

/// A CSV file being read: its header checked, its fields parsed with file:line:column errors.
struct Table<'a> {
    path: &'a Path,
    header: csv::StringRecord,
    rows: csv::StringRecordsIntoIter<std::fs::File>,
}

impl<'a> Table<'a> {
    fn open(path: &'a Path) -> Result<Self, CsvError> {
        let mut rdr = csv::ReaderBuilder::new()
            .has_headers(true)
            .flexible(true)
            .trim(csv::Trim::All)
            .from_path(path)
            .map_err(|e| error(path, 0, 0, e.to_string()))?;
        let header = rdr.headers().map_err(|e| error(path, 1, 0, e.to_string()))?.clone();
        Ok(Self {
            path,
            header,
            rows: rdr.into_records(),
        })
    }

    /// Checks the header against `want`, column by column.
    fn expect_header(&self, want: &[String], why: &str) -> Result<(), CsvError> {
        if self.header.len() != want.len() {
            return Err(self.err(
                1,
                0,
                format!("header has {} columns, {why} need {}", self.header.len(), want.len()),
            ));
        }
        for (c, (got, want)) in self.header.iter().zip(want).enumerate() {
            if got != want {
                return Err(self.err(
                    1,
                    c + 1,
                    format!("header column {} is `{got}`, expected `{want}`", c + 1),
                ));
            }
        }
        Ok(())
    }

    /// The next row (its line and fields), checked for the header's width.
    fn next_row(&mut self) -> Option<Result<(u64, csv::StringRecord), CsvError>> {
        let rec = match self.rows.next()? {
            Ok(r) => r,
            Err(e) => return Some(Err(self.err(e.position().map_or(0, |p| p.line()), 0, e.to_string()))),
        };
        let line = rec.position().map_or(0, |p| p.line());
        if rec.len() != self.header.len() {
            let msg = format!("{} columns, expected {}", rec.len(), self.header.len());
            return Some(Err(self.err(line, 0, msg)));
        }
        Some(Ok((line, rec)))
    }

    /// Field `c` of `rec` parsed as `T`; `what` names the type in the error.
    fn field<T: std::str::FromStr>(
        &self,
        line: u64,
        rec: &csv::StringRecord,
        c: usize,
        what: &str,
    ) -> Result<T, CsvError> {
        rec[c].parse::<T>().map_err(|_| {
            self.err(
                line,
                c + 1,
                format!("column `{}`: `{}` is not {what}", &self.header[c], &rec[c]),
            )
        })
    }

    fn int(&self, line: u64, rec: &csv::StringRecord, c: usize) -> Result<u64, CsvError> {
        self.field(line, rec, c, "an unsigned integer")
    }

    fn number(&self, line: u64, rec: &csv::StringRecord, c: usize) -> Result<f64, CsvError> {
        self.field(line, rec, c, "a number")
    }

    fn err(&self, line: u64, column: usize, message: String) -> CsvError {
        error(self.path, line, column, message)
    }
}

fn error(path: &Path, line: u64, column: usize, message: String) -> CsvError {
    CsvError {
        path: path.to_path_buf(),
        line,
        column,
        message,
    }
}

/// Reads a FRAMES.csv (`seq,stamp_ns[,received_ns],u0,v0,...`) for a target of `points`
/// points. `nan` marks a point not seen; both coordinates of a point must be `nan`
/// together. `received_ns`, when present, must not precede the capture.
pub fn read_frames(path: &Path, points: usize) -> Result<Vec<Recorded>, CsvError> {
    let mut t = Table::open(path)?;
    let with_receipt = t.header.get(2) == Some("received_ns");
    let mut want = vec!["seq".to_string(), "stamp_ns".to_string()];
    if with_receipt {
        want.push("received_ns".to_string());
    }
    let first = want.len();
    for i in 0..points {
        want.push(format!("u{i}"));
        want.push(format!("v{i}"));
    }
    t.expect_header(&want, &format!("the configuration's {points} points"))?;
    let mut frames = Vec::new();
    while let Some(row) = t.next_row() {
        let (line, rec) = row?;
        let mut f = Frame {
            seq: t.int(line, &rec, 0)?,
            stamp_ns: t.int(line, &rec, 1)?,
            count: points,
            points: PointSet::default(),
        };
        let received_ns = match with_receipt {
            true => Some(t.int(line, &rec, 2)?),
            false => None,
        };
        if received_ns.is_some_and(|r| r < f.stamp_ns) {
            return Err(t.err(line, 3, "received_ns is before the capture stamp_ns".to_string()));
        }
        f.points.len = points;
        for i in 0..points {
            let c = first + 2 * i;
            let (u, v) = (t.number(line, &rec, c)?, t.number(line, &rec, c + 1)?);
            match (u.is_nan(), v.is_nan()) {
                (false, false) => {
                    f.points.xy[i] = nalgebra::Vector2::new(u, v);
                    f.points.valid |= 1 << i;
                }
                (true, true) => {}
                _ => {
                    let msg = format!("point {i} has one coordinate `nan`: both or neither");
                    return Err(t.err(line, c + 1, msg));
                }
            }
        }
        frames.push(Recorded { frame: f, received_ns });
    }
    Ok(frames)
}

/// Reads a ROBOT.csv ([`ROBOT_HEADER`]). The values are taken as written: servod's own
/// checks (finite, unit quaternion, increasing, speed bound) judge them during the replay,
/// as they judge the robot-state service live.
pub fn read_robot(path: &Path) -> Result<Vec<RobotSample>, CsvError> {
    let mut t = Table::open(path)?;
    let want: Vec<String> = ROBOT_HEADER.iter().map(|s| s.to_string()).collect();
    t.expect_header(&want, "robot states")?;
    let mut states = Vec::new();
    while let Some(row) = t.next_row() {
        let (line, rec) = row?;
        let mut v = [0.0; 13];
        for (k, x) in v.iter_mut().enumerate() {
            *x = t.number(line, &rec, 2 + k)?;
        }
        states.push(RobotSample {
            publisher: 1,
            seq: t.int(line, &rec, 0)?,
            stamp_ns: t.int(line, &rec, 1)?,
            position: [v[0], v[1], v[2]],
            orientation: [v[3], v[4], v[5], v[6]],
            twist: [v[7], v[8], v[9], v[10], v[11], v[12]],
            // The rows are the camera's poses (docs: `servod replay --robot`).
            body: Some(Body::Camera),
            camera_in_flange: ([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
        });
    }
    Ok(states)
}

/// Runs the frames through a fresh pipeline; one command per frame, when it is used.
///
/// The replay clock is the latest time seen so far (a recording has no other clock): a
/// frame is used at its `received_ns`, or at its capture when the recording has no
/// receipts. Every robot state stamped up to then is taken in first, in file order, as the
/// live loop takes in the robot-state service. The live loop's rules apply as they would
/// have: a row whose stamp lies further back than the frame timeout is `too_old`, a row
/// with a repeated seq is refused, frozen points go stale, a bad robot state is refused.
/// Only the future-stamp rules cannot fire, as nothing is ahead of this clock.
pub fn run(cfg: &Config, frames: &[Recorded], robot: &[RobotSample]) -> Vec<Command> {
    let mut p = Pipeline::new(cfg);
    let mut now = 0u64;
    let mut states = robot.iter().peekable();
    frames
        .iter()
        .map(|r| {
            now = now.max(r.used_ns());
            // Each state as if received the moment it was stamped.
            while let Some(s) = states.next_if(|s| s.stamp_ns <= now) {
                let _ = p.observe_robot(s.stamp_ns, s);
            }
            p.tick(now, Some(&r.frame))
        })
        .collect()
}

/// Writes COMMANDS.csv: `seq,vx,vy,vz,wx,wy,wz,status`, shortest round-trip f64 formatting.
pub fn write_commands(out: &mut dyn Write, frames: &[Recorded], commands: &[Command]) -> std::io::Result<()> {
    let mut w = csv::Writer::from_writer(out);
    w.write_record(["seq", "vx", "vy", "vz", "wx", "wy", "wz", "status"])?;
    for (f, c) in frames.iter().zip(commands) {
        w.write_field(f.frame.seq.to_string())?;
        for v in c.screw.iter() {
            w.write_field(format!("{v:?}"))?;
        }
        w.write_field(c.status.as_str())?;
        w.write_record(None::<&[u8]>)?;
    }
    w.flush()
}

/// Writes a FRAMES.csv as [`read_frames`] reads it: `seq,stamp_ns[,received_ns],u0,v0,…`
/// for a target of `points` points, `nan` for a point not seen, shortest round-trip floats.
pub struct FramesWriter<W: Write> {
    csv: csv::Writer<W>,
    points: usize,
    with_receipt: bool,
}

impl<W: Write> FramesWriter<W> {
    /// Starts the file with its header; `with_receipt` adds the `received_ns` column.
    pub fn new(out: W, points: usize, with_receipt: bool) -> std::io::Result<Self> {
        let mut csv = csv::Writer::from_writer(out);
        csv.write_field("seq")?;
        csv.write_field("stamp_ns")?;
        if with_receipt {
            csv.write_field("received_ns")?;
        }
        for i in 0..points {
            csv.write_field(format!("u{i}"))?;
            csv.write_field(format!("v{i}"))?;
        }
        csv.write_record(None::<&[u8]>)?;
        Ok(Self {
            csv,
            points,
            with_receipt,
        })
    }

    /// One frame: its seq, capture stamp, receipt (when the file has the column) and points.
    pub fn write(
        &mut self,
        seq: u64,
        stamp_ns: u64,
        received_ns: Option<u64>,
        points: &PointSet,
    ) -> std::io::Result<()> {
        self.csv.write_field(seq.to_string())?;
        self.csv.write_field(stamp_ns.to_string())?;
        if self.with_receipt {
            self.csv.write_field(received_ns.unwrap_or(stamp_ns).to_string())?;
        }
        for i in 0..self.points {
            let (u, v) = match points.is_valid(i) {
                true => (format!("{:?}", points.xy[i].x), format!("{:?}", points.xy[i].y)),
                false => ("nan".to_string(), "nan".to_string()),
            };
            self.csv.write_field(u)?;
            self.csv.write_field(v)?;
        }
        Ok(self.csv.write_record(None::<&[u8]>)?)
    }

    /// The output, flushed.
    pub fn into_inner(self) -> std::io::Result<W> {
        self.csv.into_inner().map_err(|e| e.into_error())
    }
}

/// Writes a ROBOT.csv as [`read_robot`] reads it ([`ROBOT_HEADER`]), shortest round-trip floats.
pub struct RobotWriter<W: Write> {
    csv: csv::Writer<W>,
}

impl<W: Write> RobotWriter<W> {
    /// Starts the file with its header.
    pub fn new(out: W) -> std::io::Result<Self> {
        let mut csv = csv::Writer::from_writer(out);
        csv.write_record(ROBOT_HEADER)?;
        Ok(Self { csv })
    }

    /// One robot state as the robot-state service carries it.
    pub fn write(&mut self, s: &RobotSample) -> std::io::Result<()> {
        self.csv.write_field(s.seq.to_string())?;
        self.csv.write_field(s.stamp_ns.to_string())?;
        for x in s.position.iter().chain(&s.orientation).chain(&s.twist) {
            self.csv.write_field(format!("{x:?}"))?;
        }
        Ok(self.csv.write_record(None::<&[u8]>)?)
    }

    /// The output, flushed.
    pub fn into_inner(self) -> std::io::Result<W> {
        self.csv.into_inner().map_err(|e| e.into_error())
    }
}
