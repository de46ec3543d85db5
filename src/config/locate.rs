//! Turning a byte offset in a TOML document into what a person needs to fix it: the line
//! number and the dotted key path (`camera[2].source.backend`).
//!
//! `toml` reports errors with a byte span but (publicly) without the key path, and serde's
//! semantic errors (`unknown field`, `invalid type`) name at most the last key. Rather than a
//! second parser, this walks the document line by line, tracking the current table header
//! (`[a.b]`, and `[[camera]]` occurrences to number array elements), then reads the key on the
//! error's line, descending into an inline table when the offset lies inside one. That covers
//! how config files are written (one key per line, table headers, small inline tables); for
//! anything odder the line number is still exact and the path is the nearest enclosing one.
//! Nothing here can panic on arbitrary text (`locate_never_panics` proptest).

use std::collections::HashMap;
use std::ops::Range;

/// Where something is in a TOML document.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Location {
    /// 1-based line number.
    pub line: usize,
    /// Dotted key path, array elements numbered from 0: `camera[1].calibration.pose`.
    pub key: String,
}

/// One line, classified.
enum Line<'a> {
    /// `[a.b]` or `[[a.b]]`: the resolved path of the table it opens.
    Header(String),
    /// `key = …`: the (possibly dotted) key text and the byte offset of the `=` in the line.
    KeyValue(&'a str, usize),
    /// Blank, comment or continuation of a multi-line value.
    Other,
}

/// Line and key path of byte `offset` in `text`. An offset past the end points at the last line.
pub fn locate(text: &str, offset: usize) -> Location {
    let offset = offset.min(text.len());
    let mut table = String::new();
    // How many times each `[[array]]` header path has been seen (its current index).
    let mut array_counts: HashMap<String, usize> = HashMap::new();
    let mut last_key: Option<String> = None;
    let mut pos = 0usize;
    let mut line_no = 0usize;
    for raw_line in text.split_inclusive('\n') {
        line_no += 1;
        let start = pos;
        let end = pos + raw_line.len();
        pos = end;
        let line = raw_line.trim_end_matches(['\n', '\r']);
        let here = offset >= start && (offset < end || end == text.len());
        match classify(line, &mut array_counts) {
            Line::Header(path) => {
                table = path;
                last_key = None;
                if here {
                    return Location {
                        line: line_no,
                        key: table,
                    };
                }
            }
            Line::KeyValue(key, eq) => {
                let key = join(&table, &normalise_key(key));
                if here {
                    let col = offset - start;
                    let key = match inline_key(line, eq, col) {
                        Some(inner) => join(&key, &inner),
                        None => key,
                    };
                    return Location { line: line_no, key };
                }
                last_key = Some(key);
            }
            Line::Other => {
                if here {
                    let key = last_key.clone().unwrap_or_else(|| table.clone());
                    return Location { line: line_no, key };
                }
            }
        }
    }
    Location {
        line: line_no.max(1),
        key: last_key.unwrap_or(table),
    }
}

/// 1-based line of byte `offset`.
pub fn line_of(text: &str, offset: usize) -> usize {
    let offset = offset.min(text.len());
    text.as_bytes()[..offset]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// `span` widened to the end of the table it lies in: up to the next table header line
/// (`[…]` / `[[…]]`) after it, or the end of the text. `toml` spans a table's value by its
/// header (`[camera.source]`) or its first dotted key (`source.backend`), not its body, so
/// a key inside it is searched for here. A continuation line that starts with `[` (a nested
/// array) ends the extent early; the search then falls back to the table's line.
pub fn table_extent(text: &str, span: Range<usize>) -> Range<usize> {
    let start = span.start.min(text.len());
    let mut pos = span.end.clamp(start, text.len());
    // From the line after the one the span ends on (a byte search: `pos` need not be a
    // character boundary; the byte after a newline is one).
    match text.as_bytes()[pos..].iter().position(|&b| b == b'\n') {
        Some(nl) => pos += nl + 1,
        None => return start..text.len(),
    }
    // A header's sub-tables (`[[camera.source.faults]]` under `[camera.source]`) are part of it.
    let own = header_name(text.get(start..).unwrap_or(""));
    for line in text[pos..].split_inclusive('\n') {
        if line.trim_start().starts_with('[') {
            let inside = match (&own, header_name(line)) {
                (Some(own), Some(name)) => name.starts_with(&format!("{own}.")),
                _ => false,
            };
            if !inside {
                return start..pos;
            }
        }
        pos += line.len();
    }
    start..text.len()
}

/// The normalised table name of a header at the start of `text` (`[a.b]`, `[[a.b]]`).
fn header_name(text: &str) -> Option<String> {
    let t = text.trim_start();
    let (open, close) = if t.starts_with("[[") {
        ("[[", "]]")
    } else {
        ("[", "]")
    };
    let body = t.strip_prefix(open)?;
    let end = body.find(close)?;
    Some(normalise_key(&body[..end]))
}

/// The location of the line defining `key` (the last path element, as written) inside `span`,
/// e.g. to point an "unknown field `fps`" error at the `fps = …` line instead of its table.
/// A line whose own key ends in `key` wins, and of those one inside `table` (a key path, when
/// given: the table the error is about, so that `source.profile` is found, not an earlier
/// `calibration.profile`); only then a `key = …` inside a line's inline table. Comment lines
/// never match.
pub fn find_key_in(
    text: &str,
    span: Range<usize>,
    key: &str,
    table: Option<&str>,
) -> Option<Location> {
    let start = span.start.min(text.len());
    let end = span.end.min(text.len());
    if !text.is_char_boundary(start) || !text.is_char_boundary(end) {
        return None;
    }
    let in_table = |loc: &Location| {
        table.is_none_or(|t| t.is_empty() || loc.key.starts_with(&format!("{t}.")))
    };
    let mut own: Option<Location> = None;
    let mut inline: Option<Location> = None;
    let mut pos = start;
    for raw_line in text[start..end].split_inclusive('\n') {
        let line = raw_line.trim_start();
        let lead = raw_line.len() - line.len();
        if !line.starts_with('#') {
            if let Some(eq) = line.find('=') {
                let own_key = normalise_key(&line[..eq]);
                if own_key.rsplit('.').next() == Some(key) && own.is_none() {
                    let loc = locate(text, pos + lead);
                    if in_table(&loc) {
                        own = Some(loc);
                        break;
                    }
                }
            }
            for (i, _) in line.match_indices(key) {
                let before_ok = i == 0 || line[..i].ends_with([',', '{', ' ', '.', '"']);
                let after = line[i + key.len()..].trim_start_matches('"').trim_start();
                let in_comment = line[..i].contains('#');
                if before_ok && after.starts_with('=') && !in_comment && inline.is_none() {
                    // Just past its `=`: there the inner key is the one being defined.
                    let value = line.len() - after.len() + 1;
                    inline = Some(locate(text, pos + lead + value));
                }
            }
        }
        pos += raw_line.len();
    }
    own.or(inline)
}

/// The location of the first line inside `span`, not a comment, whose own key ends in `key`
/// and whose value starts with `value` as written (`at-frame = "x"`): which of several
/// same-named keys (one per `[[camera.source.faults]]` table) holds a bad value.
pub fn find_key_with_value(
    text: &str,
    span: Range<usize>,
    key: &str,
    value: &str,
) -> Option<Location> {
    lines_in(text, span).find_map(|(pos, raw_line)| {
        let line = raw_line.trim_start();
        let eq = line.find('=').filter(|_| !line.starts_with('#'))?;
        (normalise_key(&line[..eq]).rsplit('.').next() == Some(key)
            && line[eq + 1..].trim_start().starts_with(value))
        .then(|| locate(text, pos + raw_line.len() - line.len()))
    })
}

/// The lines of `text` inside `span` (from its start, whole lines as `split_inclusive`
/// gives them), each with its byte offset; none if `span` is not on character boundaries.
fn lines_in(text: &str, span: Range<usize>) -> impl Iterator<Item = (usize, &str)> {
    let start = span.start.min(text.len());
    let end = span.end.min(text.len());
    let body = text.get(start..end).unwrap_or("");
    body.split_inclusive('\n').scan(start, |pos, line| {
        let at = *pos;
        *pos += line.len();
        Some((at, line))
    })
}

/// The location of the first table header inside `span` whose name ends in `.key`
/// (`[[camera.source.faults]]` for `faults`), named without its element number: which of
/// several such tables an error is about is not known here.
pub fn find_header_in(text: &str, span: Range<usize>, key: &str) -> Option<Location> {
    let suffix = format!(".{key}");
    let (pos, _) = lines_in(text, span)
        .find(|(_, line)| header_name(line).is_some_and(|n| n.ends_with(&suffix)))?;
    let mut loc = locate(text, pos);
    if loc.key.ends_with(']') {
        if let Some(open) = loc.key.rfind('[') {
            loc.key.truncate(open);
        }
    }
    Some(loc)
}

/// Byte offset of `"value"` (or `'value'`) inside `span`, on a line that is not a comment and
/// before any comment on its line.
pub fn find_quoted_value(text: &str, span: Range<usize>, value: &str) -> Option<usize> {
    for (pos, line) in lines_in(text, span) {
        let code = line.split('#').next().unwrap_or("");
        for q in ['"', '\''] {
            if let Some(i) = code.find(&format!("{q}{value}{q}")) {
                return Some(pos + i);
            }
        }
    }
    None
}

/// The key path of the table `span` is the value of: a header's path (`[camera.source]`), an
/// inline table's key (`source = { … }`), or, for a dotted table (toml spans it by its first
/// segment, `source` of `source.backend = …`), the path up to that segment, not the whole
/// dotted key. For any other span, the path [`locate`] gives at its start.
pub fn table_path(text: &str, span: Range<usize>) -> Location {
    let mut loc = locate(text, span.start);
    let word = text
        .get(span.start.min(text.len())..span.end.min(text.len()))
        .unwrap_or("")
        .trim()
        .trim_matches('"');
    let bare = !word.is_empty()
        && word
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if bare {
        let segments: Vec<&str> = loc.key.split('.').collect();
        let at = segments
            .iter()
            .rposition(|s| *s == word || s.strip_prefix(word).is_some_and(|r| r.starts_with('[')));
        if let Some(i) = at {
            loc.key = segments[..=i].join(".");
        }
    }
    loc
}

/// `name` (a header's table) with the longest array it lies in numbered by its current
/// element: `camera.source` -> `camera[1].source`. `nested_only`: not the array itself.
fn in_current_element(
    name: &str,
    array_counts: &HashMap<String, usize>,
    nested_only: bool,
) -> String {
    // The longest array whose name is `name` or a dotted prefix of it: looked up prefix by
    // prefix (a few per header), not by scanning every array seen so far.
    let mut end = name.len();
    let mut whole = true;
    loop {
        let prefix = &name[..end];
        if !(whole && nested_only) {
            if let Some(&count) = array_counts.get(prefix) {
                return format!("{prefix}[{}]{}", count.saturating_sub(1), &name[end..]);
            }
        }
        whole = false;
        match prefix.rfind('.') {
            Some(dot) => end = dot,
            None => return name.to_owned(),
        }
    }
}

fn classify<'a>(line: &'a str, array_counts: &mut HashMap<String, usize>) -> Line<'a> {
    let t = line.trim_start();
    if t.starts_with("[[") {
        if let Some(close) = t.find("]]") {
            let name = normalise_key(&t[2..close]);
            // `[[camera.source.faults]]` under `[[camera]]`: an array of the current element,
            // numbered within it.
            let path = in_current_element(&name, array_counts, true);
            let n = array_counts.entry(path.clone()).or_insert(0);
            let index = *n;
            *n += 1;
            return Line::Header(format!("{path}[{index}]"));
        }
    } else if t.starts_with('[') {
        if let Some(close) = t.find(']') {
            let name = normalise_key(&t[1..close]);
            // `[camera.source]` after `[[camera]]`: the source of the current element.
            return Line::Header(in_current_element(&name, array_counts, false));
        }
    } else if !t.starts_with('#') {
        if let Some(eq) = find_eq(line) {
            let key = line[..eq].trim();
            if !key.is_empty() && is_key_text(key) {
                return Line::KeyValue(key, eq);
            }
        }
    }
    Line::Other
}

/// A TOML key as written: bare parts of letters, digits, `-` and `_`, joined by dots, and
/// quoted parts holding anything (a quoted key may hold any character, e.g. a stray
/// right-to-left mark).
fn is_key_text(key: &str) -> bool {
    let mut quote: Option<char> = None;
    key.chars().all(|c| match (quote, c) {
        (None, '"' | '\'') => {
            quote = Some(c);
            true
        }
        (Some(q), c) if c == q => {
            quote = None;
            true
        }
        (Some(_), _) => true,
        (None, c) => c.is_alphanumeric() || "-_. ".contains(c),
    })
}

/// Byte offset of the first `=` outside quotes.
fn find_eq(line: &str) -> Option<usize> {
    let mut quote: Option<char> = None;
    for (i, c) in line.char_indices() {
        match (quote, c) {
            (None, '"' | '\'') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            (None, '=') => return Some(i),
            (None, '#') => return None,
            _ => {}
        }
    }
    None
}

/// The key of an inline table entry at column `col` (after the line's own `=` at `eq`), as a
/// dotted path relative to the line's key: `pose = { x = 0, pitch = "a" }` → `pitch`.
fn inline_key(line: &str, eq: usize, col: usize) -> Option<String> {
    let value = line.get(eq + 1..)?;
    if !value.trim_start().starts_with('{') {
        return None;
    }
    let col = col.checked_sub(eq + 1)?;
    let upto = value.get(..col.min(value.len()))?;
    let mut path: Vec<String> = Vec::new();
    let mut depth_keys: Vec<Option<String>> = Vec::new();
    let mut current = String::new();
    let mut quote: Option<char> = None;
    for c in upto.chars() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            // A quoted key's text (`"pose" = { … }`); a quoted value's is cleared at the next
            // `,` or `}`.
            (Some(_), c) => current.push(c),
            (None, '"' | '\'') => quote = Some(c),
            (None, '{') => {
                depth_keys.push(None);
                current.clear();
            }
            (None, '}') => {
                depth_keys.pop();
                if let Some(Some(_)) = depth_keys.last() {
                    // keep the enclosing key until the next ','
                }
                current.clear();
            }
            (None, '=') => {
                if let Some(slot) = depth_keys.last_mut() {
                    *slot = Some(normalise_key(current.trim()));
                }
                current.clear();
            }
            (None, ',') => {
                if let Some(slot) = depth_keys.last_mut() {
                    *slot = None;
                }
                current.clear();
            }
            (None, c) => current.push(c),
        }
    }
    for k in depth_keys.into_iter().flatten() {
        path.push(k);
    }
    if path.is_empty() {
        None
    } else {
        Some(path.join("."))
    }
}

fn normalise_key(key: &str) -> String {
    key.split('.')
        .map(|part| part.trim().trim_matches('"').trim_matches('\''))
        .collect::<Vec<_>>()
        .join(".")
}

fn join(table: &str, key: &str) -> String {
    if table.is_empty() {
        key.to_string()
    } else {
        format!("{table}.{key}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DOC: &str = "workers = 2\n\n[freespace]\nbins = 720\n\n[[camera]]\nid = \"a\"\n[camera.source]\nbackend = \"replay\"\n\n[[camera]]\nid = \"b\"\npose = { x = 0.0, pitch = \"oops\" }\n[camera.calibration]\nprofile = \"dfk21af04\"\n";

    fn at(needle: &str) -> Location {
        locate(DOC, DOC.find(needle).unwrap())
    }

    #[test]
    fn a_top_level_key_is_named_with_its_line() {
        assert_eq!(
            at("2\n"),
            Location {
                line: 1,
                key: "workers".into()
            }
        );
    }

    #[test]
    fn a_key_in_a_table_gets_the_table_prefix() {
        assert_eq!(
            at("720"),
            Location {
                line: 4,
                key: "freespace.bins".into()
            }
        );
    }

    #[test]
    fn array_of_tables_elements_are_numbered_and_subtables_attach_to_the_current_one() {
        assert_eq!(
            at("\"replay\""),
            Location {
                line: 9,
                key: "camera[0].source.backend".into()
            }
        );
        assert_eq!(
            at("\"b\""),
            Location {
                line: 12,
                key: "camera[1].id".into()
            }
        );
        assert_eq!(
            at("\"dfk"),
            Location {
                line: 15,
                key: "camera[1].calibration.profile".into()
            }
        );
    }

    #[test]
    fn an_offset_inside_an_inline_table_names_the_inner_key() {
        assert_eq!(
            at("\"oops\""),
            Location {
                line: 13,
                key: "camera[1].pose.pitch".into()
            }
        );
    }

    #[test]
    fn a_key_is_found_inside_a_span() {
        let start = DOC.find("[camera.source]").unwrap();
        let loc = find_key_in(DOC, start..DOC.len(), "backend", None).unwrap();
        assert_eq!(
            loc,
            Location {
                line: 9,
                key: "camera[0].source.backend".into()
            }
        );
    }

    #[test]
    fn a_tables_extent_runs_from_its_header_to_the_next_one() {
        // toml 0.9 spans `[camera.source]` by its header only.
        let header = DOC.find("[camera.source]").unwrap();
        let span = header..header + "[camera.source]".len();
        let extent = table_extent(DOC, span.clone());
        assert_eq!(
            &DOC[extent.clone()],
            "[camera.source]\nbackend = \"replay\"\n\n"
        );
        assert_eq!(find_key_in(DOC, span, "backend", None), None);
        assert_eq!(find_key_in(DOC, extent, "backend", None).unwrap().line, 9);
        // A sub-table belongs to its parent's extent, a sibling does not.
        let nested = "[a]\nx = 1\n[[a.b]]\ny = 2\n[c]\nz = 3\n";
        assert_eq!(
            &nested[table_extent(nested, 0..3)],
            "[a]\nx = 1\n[[a.b]]\ny = 2\n"
        );
        assert_eq!(header_name(" [[ a . \"b\" ]]"), Some("a.b".into()));
        assert_eq!(header_name("x = 1"), None);
        // The last table runs to the end of the text.
        let last = DOC.find("[camera.calibration]").unwrap();
        assert_eq!(table_extent(DOC, last..last + 3).end, DOC.len());
    }

    proptest::proptest! {
        #[test]
        fn locate_never_panics(text in "\\PC{0,200}", offset in 0usize..300, len in 0usize..50) {
            let loc = locate(&text, offset);
            proptest::prop_assert!(loc.line >= 1);
            let _ = find_key_in(&text, offset.min(text.len())..text.len(), "a", None);
            let extent = table_extent(&text, offset..offset + len);
            proptest::prop_assert!(extent.start <= extent.end && extent.end <= text.len());
            let _ = find_key_in(&text, extent, "a", Some("b"));
            let _ = table_path(&text, offset..offset + len);
            let _ = find_quoted_value(&text, offset..offset + len, "a");
            let _ = find_key_with_value(&text, offset..text.len(), "a", "\"");
            let _ = find_header_in(&text, offset..offset + len, "a");
            let _ = line_of(&text, offset);
        }
    }
}
