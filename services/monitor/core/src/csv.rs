//! Buffered CSV time-series recording.
//!
//! A [`CsvWriter`] writes one header line of column names and then one line
//! per [`CsvWriter::write_row`]. Values are written with Rust's shortest
//! round-trip float formatting, so [`read_csv`] gives back exactly the bits
//! that were recorded (negative zero, subnormals and infinities included;
//! every `NaN` is written as `NaN` and reads back as the canonical quiet NaN,
//! so a NaN's sign and payload are not kept). The file is plain
//! comma-separated text without quoting, which
//! spreadsheets, pandas and `gnuplot` read as is.
//!
//! Rows go through a [`BufWriter`]; dropping the writer flushes it
//! best-effort, so an early exit (an error path, a `?`, a panic that unwinds)
//! loses nothing that was recorded. Call [`CsvWriter::finish`] to learn
//! whether the last flush succeeded.

use std::fmt::Write as _;
use std::fs::File;
use std::io::{self, BufWriter, Write as _};
use std::path::{Path, PathBuf};

/// What can go wrong creating, writing or reading a CSV recording.
///
/// Every variant names the file; the `Display` text says which file and what
/// went wrong.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created (missing directory, permissions, ...).
    #[error("cannot create CSV file {}: {source}", path.display())]
    Create {
        /// The file that was to be created.
        path: PathBuf,
        /// The underlying I/O error.
        source: io::Error,
    },
    /// Writing or flushing to the file failed (disk full, ...).
    #[error("cannot write to CSV file {}: {source}", path.display())]
    Write {
        /// The file being written.
        path: PathBuf,
        /// The underlying I/O error.
        source: io::Error,
    },
    /// The header would have no columns.
    #[error("CSV file {}: a recording needs at least one column", path.display())]
    NoColumns {
        /// The file that was to be created.
        path: PathBuf,
    },
    /// A column name is empty or holds a comma, a double quote or a line
    /// break, which this unquoted format cannot represent.
    #[error(
        "CSV file {}: column name {name:?} is empty or contains a comma, quote or line break",
        path.display()
    )]
    InvalidColumnName {
        /// The file that was to be created.
        path: PathBuf,
        /// The offending column name.
        name: String,
    },
    /// A row to write has a different number of values than the header has
    /// columns.
    #[error(
        "CSV file {}: row has {got} values but the header has {expected} columns",
        path.display()
    )]
    ColumnCount {
        /// The file being written.
        path: PathBuf,
        /// Number of columns in the header.
        expected: usize,
        /// Number of values in the rejected row.
        got: usize,
    },
    /// The file could not be opened or read.
    #[error("cannot read CSV file {}: {source}", path.display())]
    Read {
        /// The file being read.
        path: PathBuf,
        /// The underlying I/O error.
        source: io::Error,
    },
    /// The file being read has no header line.
    #[error("CSV file {} is empty: no header line", path.display())]
    MissingHeader {
        /// The file being read.
        path: PathBuf,
    },
    /// A data line of the file being read has a different number of fields
    /// than the header has columns.
    #[error(
        "CSV file {} line {line}: {got} fields but the header has {expected} columns",
        path.display()
    )]
    RaggedRow {
        /// The file being read.
        path: PathBuf,
        /// 1-based line number in the file.
        line: usize,
        /// Number of columns in the header.
        expected: usize,
        /// Number of fields found on the line.
        got: usize,
    },
    /// A field of the file being read is not a floating-point number.
    #[error(
        "CSV file {} line {line}, column {column:?}: {text:?} is not a number",
        path.display()
    )]
    Parse {
        /// The file being read.
        path: PathBuf,
        /// 1-based line number in the file.
        line: usize,
        /// Name of the column (from the header).
        column: String,
        /// The text that did not parse.
        text: String,
    },
}

/// A buffered writer of a CSV time series: a header of column names, then
/// rows of `f64` values.
///
/// ```no_run
/// # fn main() -> Result<(), twip_monitor::RecordError> {
/// use twip_monitor::CsvWriter;
/// let mut w = CsvWriter::create("run.csv".as_ref(), &["t", "theta"])?;
/// w.write_row(&[0.0, 0.02])?;
/// let path = w.finish()?;
/// # let _ = path; Ok(()) }
/// ```
#[derive(Debug)]
pub struct CsvWriter {
    path: PathBuf,
    /// `None` only after [`CsvWriter::finish`] has taken it.
    out: Option<BufWriter<File>>,
    columns: usize,
    rows: u64,
    /// Reused line buffer, so a row costs no allocation.
    line: String,
}

impl CsvWriter {
    /// Creates (or truncates) the file at `path` and writes the header line.
    ///
    /// Column names must be non-empty and free of commas, double quotes and
    /// line breaks; there must be at least one.
    pub fn create(path: &Path, columns: &[&str]) -> Result<CsvWriter, RecordError> {
        if columns.is_empty() {
            return Err(RecordError::NoColumns {
                path: path.to_path_buf(),
            });
        }
        if let Some(bad) = columns
            .iter()
            .find(|c| c.is_empty() || c.contains([',', '"', '\n', '\r']))
        {
            return Err(RecordError::InvalidColumnName {
                path: path.to_path_buf(),
                name: (*bad).to_owned(),
            });
        }
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let mut writer = CsvWriter {
            path: path.to_path_buf(),
            out: Some(BufWriter::with_capacity(64 * 1024, file)),
            columns: columns.len(),
            rows: 0,
            line: String::with_capacity(32 * columns.len()),
        };
        writer.line.push_str(&columns.join(","));
        writer.line.push('\n');
        writer.write_line()?;
        Ok(writer)
    }

    /// Appends one row. `values` must have exactly as many entries as the
    /// header has columns; otherwise nothing is written and
    /// [`RecordError::ColumnCount`] is returned.
    pub fn write_row(&mut self, values: &[f64]) -> Result<(), RecordError> {
        if values.len() != self.columns {
            return Err(RecordError::ColumnCount {
                path: self.path.clone(),
                expected: self.columns,
                got: values.len(),
            });
        }
        self.line.clear();
        for (i, &v) in values.iter().enumerate() {
            if i > 0 {
                self.line.push(',');
            }
            push_f64(&mut self.line, v);
        }
        self.line.push('\n');
        self.write_line()?;
        self.rows += 1;
        Ok(())
    }

    /// Flushes buffered rows to the operating system.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        match self.out.as_mut() {
            Some(out) => out.flush().map_err(|source| RecordError::Write {
                path: self.path.clone(),
                source,
            }),
            None => Ok(()),
        }
    }

    /// Flushes and closes the file, returning its path.
    pub fn finish(mut self) -> Result<PathBuf, RecordError> {
        self.flush()?;
        // Nothing is left to flush, so Drop has nothing to do.
        self.out = None;
        Ok(std::mem::take(&mut self.path))
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Number of data rows written so far (the header not counted).
    pub fn rows_written(&self) -> u64 {
        self.rows
    }

    fn write_line(&mut self) -> Result<(), RecordError> {
        match self.out.as_mut() {
            Some(out) => out
                .write_all(self.line.as_bytes())
                .map_err(|source| RecordError::Write {
                    path: self.path.clone(),
                    source,
                }),
            None => Ok(()),
        }
    }
}

impl Drop for CsvWriter {
    /// Flushes best-effort: an error cannot be reported from `drop`, so use
    /// [`CsvWriter::finish`] where it matters.
    fn drop(&mut self) {
        if let Some(out) = self.out.as_mut() {
            let _ = out.flush();
        }
    }
}

/// Appends `v` in the shortest text that parses back to the same bits.
///
/// Ordinary magnitudes use `{}` (`0.1`, `-0`, `12.5`, `NaN`, `inf`); very
/// small or very large ones use `{:e}` (`1e-300`, `2.5e20`), which is the same
/// shortest digit string with an exponent, so `1e-300` does not become a
/// 300-digit decimal. Both forms parse back bit-exact with `str::parse::<f64>`
/// and are read by common CSV tools.
fn push_f64(buf: &mut String, v: f64) {
    let a = v.abs();
    // Writing into a String cannot fail.
    let _ = if a != 0.0 && a.is_finite() && !(1e-5..1e16).contains(&a) {
        write!(buf, "{v:e}")
    } else {
        write!(buf, "{v}")
    };
}

/// Reads a CSV file as written by [`CsvWriter`]: the column names and the
/// rows of values.
///
/// Fields are trimmed of surrounding blanks; blank lines are skipped; `NaN`,
/// `inf` and `-inf` are accepted. Every row must have as many fields as the
/// header.
pub fn read_csv(path: &Path) -> Result<(Vec<String>, Vec<Vec<f64>>), RecordError> {
    let text = std::fs::read_to_string(path).map_err(|source| RecordError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else {
        return Err(RecordError::MissingHeader {
            path: path.to_path_buf(),
        });
    };
    let columns: Vec<String> = header.split(',').map(|c| c.trim().to_owned()).collect();
    let mut rows = Vec::new();
    for (line, text) in lines {
        let mut row = Vec::with_capacity(columns.len());
        for (i, field) in text.split(',').enumerate() {
            let field = field.trim();
            if i >= columns.len() {
                return Err(RecordError::RaggedRow {
                    path: path.to_path_buf(),
                    line,
                    expected: columns.len(),
                    got: text.split(',').count(),
                });
            }
            let value = field.parse::<f64>().map_err(|_| RecordError::Parse {
                path: path.to_path_buf(),
                line,
                column: columns[i].clone(),
                text: field.to_owned(),
            })?;
            row.push(value);
        }
        if row.len() != columns.len() {
            return Err(RecordError::RaggedRow {
                path: path.to_path_buf(),
                line,
                expected: columns.len(),
                got: row.len(),
            });
        }
        rows.push(row);
    }
    Ok((columns, rows))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bits(rows: &[Vec<f64>]) -> Vec<Vec<u64>> {
        rows.iter().map(|r| r.iter().map(|v| v.to_bits()).collect()).collect()
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.csv");
        let rows = vec![
            vec![0.0, -0.0, 1e-300, f64::NAN],
            vec![0.1, -0.13, 5e-324, f64::INFINITY],
            vec![1.0 / 3.0, 1e300, -2.5e20, f64::NEG_INFINITY],
            vec![f64::MAX, f64::MIN_POSITIVE, 123456.789, -1e-5],
            vec![9.999e-6, 1e16, 9_999_999_999_999_998.0, 0.30000000000000004],
        ];
        let mut w = CsvWriter::create(&path, &["t", "theta", "u", "s"]).unwrap();
        for r in &rows {
            w.write_row(r).unwrap();
        }
        assert_eq!(w.rows_written(), rows.len() as u64);
        let written = w.finish().unwrap();
        assert_eq!(written, path);

        let (cols, back) = read_csv(&path).unwrap();
        assert_eq!(cols, ["t", "theta", "u", "s"]);
        // NaN != NaN, so compare bit patterns (Rust's NaN parses to the
        // canonical quiet NaN, which is what f64::NAN is).
        assert_eq!(bits(&back), bits(&rows));
        assert!(back[0][1].is_sign_negative(), "negative zero lost its sign");
        assert!(back[0][3].is_nan());
    }

    #[test]
    fn text_is_short_and_plain() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.csv");
        let mut w = CsvWriter::create(&path, &["a", "b", "c", "d", "e"]).unwrap();
        w.write_row(&[-0.0, 1e-300, f64::NAN, 0.5, 2.0]).unwrap();
        w.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text, "a,b,c,d,e\n-0,1e-300,NaN,0.5,2\n");
    }

    #[test]
    fn wrong_column_count_is_an_error_and_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.csv");
        let mut w = CsvWriter::create(&path, &["t", "x"]).unwrap();
        let err = w.write_row(&[1.0, 2.0, 3.0]).unwrap_err();
        assert!(
            matches!(
                err,
                RecordError::ColumnCount {
                    expected: 2,
                    got: 3,
                    ..
                }
            ),
            "{err:?}"
        );
        let msg = err.to_string();
        assert!(msg.contains("run.csv") && msg.contains('3') && msg.contains('2'));
        assert!(w.write_row(&[1.0]).is_err());
        w.write_row(&[1.0, 2.0]).unwrap();
        w.finish().unwrap();
        let (_, rows) = read_csv(&path).unwrap();
        assert_eq!(rows, vec![vec![1.0, 2.0]]);
    }

    #[test]
    fn bad_headers_are_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.csv");
        assert!(matches!(
            CsvWriter::create(&path, &[]),
            Err(RecordError::NoColumns { .. })
        ));
        for bad in ["a,b", "", "say \"hi\"", "x\ny"] {
            assert!(
                matches!(
                    CsvWriter::create(&path, &["t", bad]),
                    Err(RecordError::InvalidColumnName { .. })
                ),
                "{bad:?} accepted"
            );
        }
    }

    #[test]
    fn drop_flushes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.csv");
        let n = 10_000;
        {
            let mut w = CsvWriter::create(&path, &["i", "x"]).unwrap();
            for i in 0..n {
                w.write_row(&[i as f64, (i as f64).sin()]).unwrap();
            }
            // Far more than the buffer holds is written, but the tail is
            // still buffered; no finish(), no flush(): Drop must write it.
        }
        let (_, rows) = read_csv(&path).unwrap();
        assert_eq!(rows.len(), n);
        assert_eq!(rows[n - 1][0], (n - 1) as f64);
        assert_eq!(rows[n - 1][1], ((n - 1) as f64).sin());
    }

    #[test]
    fn drop_flushes_a_small_buffer_on_unwind() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.csv");
        let p = path.clone();
        let result = std::panic::catch_unwind(move || {
            let mut w = CsvWriter::create(&p, &["x"]).unwrap();
            w.write_row(&[42.0]).unwrap();
            panic!("early exit");
        });
        assert!(result.is_err());
        let (_, rows) = read_csv(&path).unwrap();
        assert_eq!(rows, vec![vec![42.0]]);
    }

    #[test]
    fn create_error_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("no-such-dir").join("run.csv");
        let err = CsvWriter::create(&path, &["t"]).unwrap_err();
        assert!(matches!(err, RecordError::Create { .. }), "{err:?}");
        assert!(err.to_string().contains("no-such-dir"), "{err}");
    }

    #[test]
    fn read_errors_say_where() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.csv");

        std::fs::write(&path, "").unwrap();
        assert!(matches!(read_csv(&path), Err(RecordError::MissingHeader { .. })));

        std::fs::write(&path, "t,x\n0,1\n1,oops\n").unwrap();
        let err = read_csv(&path).unwrap_err();
        assert!(
            matches!(&err, RecordError::Parse { line: 3, column, text, .. } if column == "x" && text == "oops"),
            "{err:?}"
        );
        assert!(err.to_string().contains("bad.csv"));

        std::fs::write(&path, "t,x\n0,1\n1\n").unwrap();
        assert!(matches!(
            read_csv(&path),
            Err(RecordError::RaggedRow {
                line: 3,
                expected: 2,
                got: 1,
                ..
            })
        ));
        std::fs::write(&path, "t,x\n0,1,2\n").unwrap();
        assert!(matches!(
            read_csv(&path),
            Err(RecordError::RaggedRow {
                line: 2,
                expected: 2,
                got: 3,
                ..
            })
        ));

        let missing = dir.path().join("missing.csv");
        assert!(matches!(read_csv(&missing), Err(RecordError::Read { .. })));
    }

    #[test]
    fn read_accepts_crlf_and_blank_lines() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("win.csv");
        std::fs::write(&path, "t, x\r\n0, 1.5\r\n\r\n1,-inf\r\n").unwrap();
        let (cols, rows) = read_csv(&path).unwrap();
        assert_eq!(cols, ["t", "x"]);
        assert_eq!(rows, vec![vec![0.0, 1.5], vec![1.0, f64::NEG_INFINITY]]);
    }
}
