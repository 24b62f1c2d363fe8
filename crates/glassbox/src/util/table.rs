//! Comma-separated text, split by the `csv` crate: the records of a file with the line each
//! starts on, fields trimmed, blank lines and `#` comment lines skipped. What the fields mean, and
//! the errors that name the file, line and field, stay with each format's parser (tracks,
//! recorded trajectories, a run's samples).

/// A record: the line it starts on (from 1) and its fields.
pub(crate) type Record = (usize, Vec<String>);

/// The records of `text`. A malformed record (an unterminated quote, invalid UTF-8) is
/// `Err((line, message))`.
pub(crate) fn records(text: &str) -> Result<Vec<Record>, (usize, String)> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    // the line of a record's first byte: the crate may start a record at the `\n` of a CRLF, so
    // line terminators at the offset are skipped first
    let bytes = text.as_bytes();
    let line_of = |byte: u64| {
        let mut b = (byte as usize).min(bytes.len());
        while b < bytes.len() && (bytes[b] == b'\r' || bytes[b] == b'\n') {
            b += 1;
        }
        1 + bytes[..b].iter().filter(|c| **c == b'\n').count()
    };
    let mut out = Vec::new();
    for r in reader.records() {
        let r = r.map_err(|e| (e.position().map_or(0, |p| line_of(p.byte())), e.to_string()))?;
        let line = r.position().map_or(0, |p| line_of(p.byte()));
        let blank = r.len() == 1 && r[0].is_empty();
        let comment = r.get(0).is_some_and(|f| f.starts_with('#'));
        if !blank && !comment {
            out.push((line, r.iter().map(str::to_string).collect()));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::records;

    #[test]
    fn records_carry_their_line_and_skip_blank_and_comment_lines() {
        let text = "x,y\n\n# a comment\n  # indented comment\n1, 2\r\n\"3\",4,5\n";
        let r = records(text).unwrap();
        let want: Vec<(usize, Vec<String>)> = vec![
            (1, vec!["x".into(), "y".into()]),
            (5, vec!["1".into(), "2".into()]),
            (6, vec!["3".into(), "4".into(), "5".into()]),
        ];
        assert_eq!(r, want);
        assert_eq!(records("").unwrap(), vec![]);
    }
}
