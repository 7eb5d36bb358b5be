//! `pipeline.toml`: one table per stage. Each table deserialises into the stage's own config
//! type (the same type its subcommand reads), with `deny_unknown_fields` and a documented default
//! for every key; a missing table or key takes its default.
//!
//! Errors name the file, the line, the dotted key and what was expected, e.g.
//! `pipeline.toml:7: fitter.helpers: expected an integer >= 0, found "four"`.
use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::path::{Path, PathBuf};

pub use super::stages::{
    ControllerConfig, EvalConfig, ExportConfig, FitterConfig, GeneratorConfig,
};
pub use super::study::StudyConfig;

/// The whole manifest: the configuration of every stage.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Manifest {
    /// `[generator]`: how the examples are made. Default: the built-in DragonLeg, 6,750 poses.
    pub generator: GeneratorConfig,
    /// `[fitter]`: skinning weights and helper bones. Default: 4 helpers, 4 influences.
    pub fitter: FitterConfig,
    /// `[controller]`: the sparse polynomial controller of each helper. Default: see the type.
    pub controller: ControllerConfig,
    /// `[eval]`: held-out evaluation. Default: see the type.
    pub eval: EvalConfig,
    /// `[export]`: glTF / Maya outputs. Default: see the type.
    pub export: ExportConfig,
    /// `[study]`: error against the number of examples. Default: off in `run`.
    pub study: StudyConfig,
}

/// A manifest that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// Not TOML at all.
    #[error("{path}:{line}: {message}")]
    Syntax { path: PathBuf, line: usize, message: String },
    /// TOML, but a key is unknown or a value has the wrong type or range.
    #[error("{path}{}: {key}: {message}", if *line > 0 { format!(":{line}") } else { String::new() })]
    Key { path: PathBuf, line: usize, key: String, message: String },
}

impl Manifest {
    /// Reads and parses the manifest at `path`.
    pub fn load(path: &Path) -> Result<Manifest, ManifestError> {
        let text = rig::io::input::read_input_text(path).map_err(|e| match e {
            rig::FormatError::Io { path, source } => ManifestError::Io { path, source },
            other => ManifestError::Key {
                path: path.into(),
                line: 0,
                key: "file".into(),
                message: other.to_string(),
            },
        })?;
        let base = Manifest { generator: asset_base(&text, path)?, ..Manifest::default() };
        let m = Manifest::parse_over(&text, path, &base)?;
        m.validate(path).map_err(|e| match e {
            // A refused value is shown on its key's line (or its table's, the deepest present).
            ManifestError::Key { path, line: 0, key, message } => {
                let line = key_line(&text, &key);
                ManifestError::Key { path, line, key, message }
            }
            other => other,
        })?;
        Ok(m)
    }

    /// [`Manifest::parse`] over the given defaults (with `[generator]` from `generator.asset`,
    /// as [`Manifest::load`] reads it); the `asset` key itself is consumed.
    pub fn parse_over(text: &str, path: &Path, base: &Manifest) -> Result<Manifest, ManifestError> {
        Manifest::layer(text, path, base, true)
    }

    /// Parses manifest text; `path` only names the file in errors. Each table is laid over the
    /// stage's default configuration (tables merge key by key, arrays are replaced whole), so
    /// a manifest states only what differs. `[controller.weights]`, when absent, is
    /// `[fitter.weights]` (the weight refit uses the fit's settings).
    /// `generator.asset` (a generator config file) is read only by [`Manifest::load`]; here it
    /// is an error, so parsing text never reads a file.
    pub fn parse(text: &str, path: &Path) -> Result<Manifest, ManifestError> {
        Manifest::layer(text, path, &Manifest::default(), false)
    }

    fn layer(
        text: &str,
        path: &Path,
        base: &Manifest,
        asset_read: bool,
    ) -> Result<Manifest, ManifestError> {
        let mut asset_unread = false;
        let m = parse_layered(text, path, base, |user, merged| {
            if let Some(g) = merged.get_mut("generator").and_then(|g| g.as_table_mut()) {
                asset_unread = g.remove("asset").is_some() && !asset_read;
            }
            let has = user
                .get("controller")
                .and_then(|c| c.as_table())
                .is_some_and(|c| c.contains_key("weights"));
            if !has {
                if let Some(w) = merged.get("fitter").and_then(|f| f.get("weights")).cloned() {
                    if let Some(c) = merged.get_mut("controller").and_then(|c| c.as_table_mut()) {
                        c.insert("weights".into(), w);
                    }
                }
            }
        })?;
        if asset_unread {
            return Err(ManifestError::Key {
                path: path.into(),
                line: 0,
                key: "generator.asset".into(),
                message: "read only from a manifest file (Manifest::load)".into(),
            });
        }
        Ok(m)
    }

    /// Checks the values the stages would refuse (before any stage runs, so that a bad
    /// `[fitter]` value is not found after a long generation).
    pub fn validate(&self, path: &Path) -> Result<(), ManifestError> {
        let bad = |key: &str, message: String| ManifestError::Key {
            path: path.into(),
            line: 0,
            key: key.into(),
            message,
        };
        // A bad stage value is named by its table, then its key within it.
        let stage_bad = |table: &str, e: fitter::FitError| match e {
            fitter::FitError::Config { field, reason } => {
                let key = field.strip_prefix(table).and_then(|k| k.strip_prefix('.'));
                bad(table, format!("invalid configuration: {}: {reason}", key.unwrap_or(&field)))
            }
            other => bad(table, other.to_string()),
        };
        self.fitter.validate().map_err(|e| stage_bad("fitter", e))?;
        self.controller.validate().map_err(|e| stage_bad("controller", e))?;
        self.eval.validate().map_err(|e| match e {
            fitter::FitError::Config { field, reason } => bad(&field, reason),
            other => bad("eval", other.to_string()),
        })?;
        // Cheap (the limb is built, not meshed; the sampling is checked without planning): any
        // bad [generator] value is reported now, by its dotted key.
        self.generator.validate().map_err(|e| match e {
            generator::GenerateError::Config { field, reason } => {
                bad(&format!("generator.{field}"), reason)
            }
            other => bad("generator", other.to_string()),
        })?;
        self.export.py.validate().map_err(|e| match e {
            rig::io::blender::BlenderError::Config { field, reason } => {
                bad(&format!("export.py.{field}"), reason)
            }
            other => bad("export.py", other.to_string()),
        })?;
        self.study.validate().map_err(|(key, message)| bad(key, message))?;
        Ok(())
    }

    /// The manifest as JSON (every key, defaults filled in): what `run.json` records and what the
    /// cache keys hash.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("manifest configs serialise to JSON")
    }

    /// Reads a manifest back from the JSON written by [`Manifest::to_json`] (as in `run.json`).
    pub fn from_json(value: &serde_json::Value, path: &Path) -> Result<Manifest, ManifestError> {
        Manifest::deserialize(value).map_err(|e| ManifestError::Key {
            path: path.into(),
            line: 0,
            key: "configuration".into(),
            message: e.to_string(),
        })
    }
}

/// The `[generator]` defaults of a manifest: the generator config file named by its
/// `generator.asset` key (a path relative to the manifest's folder, a whole file like
/// `data/stylized-dragonleg.toml`, as `generate --config` reads), else the built-in DragonLeg.
fn asset_base(text: &str, path: &Path) -> Result<GeneratorConfig, ManifestError> {
    let Ok(user) = toml::from_str::<toml::Table>(text) else {
        // The layered parse reports the syntax error with its line.
        return Ok(GeneratorConfig::default());
    };
    // The key's line, found as the layered parse finds any key's.
    let key = ["generator".to_string(), "asset".to_string()];
    let line = toml::de::DeTable::parse(text)
        .ok()
        .and_then(|d| span_of_path(d.get_ref(), &key))
        .map_or(0, |s| line_of(text, s.start));
    let key_err = |message: String| ManifestError::Key {
        path: path.into(),
        line,
        key: "generator.asset".into(),
        message,
    };
    let asset = match user.get("generator").and_then(|g| g.get("asset")) {
        None => return Ok(GeneratorConfig::default()),
        Some(toml::Value::String(a)) => a.clone(),
        Some(_) => return Err(key_err("expected a file path (a string)".into())),
    };
    let file = path.parent().unwrap_or(Path::new("")).join(&asset);
    let asset_text =
        rig::io::input::read_input_text(&file).map_err(|e| key_err(rig::error_chain(&e)))?;
    toml::from_str(&asset_text).map_err(|e| key_err(toml_error_line(&file, &asset_text, &e)))
}

/// One line for a TOML error: `FILE:LINE:COL: reason` (the `toml` crate's message is several
/// lines with a source excerpt).
pub fn toml_error_line(path: &Path, text: &str, e: &toml::de::Error) -> String {
    let msg = e.message().trim().replace('\n', " ");
    match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
            format!("{}:{line}:{col}: {msg}", path.display())
        }
        None => format!("{}: {msg}", path.display()),
    }
}

/// Deserialises `T` from TOML text laid over `defaults` (see [`Manifest::parse`]); `fixup`
/// may adjust the merged table (it also sees the user's). Errors name the dotted key (found from
/// the error's span), the line in the user's file and what was expected, in plain words.
pub fn parse_layered<T: serde::de::DeserializeOwned + Serialize>(
    text: &str,
    path: &Path,
    defaults: &T,
    fixup: impl FnOnce(&toml::Table, &mut toml::Table),
) -> Result<T, ManifestError> {
    let user_doc = match toml::de::DeTable::parse(text) {
        Ok(d) => d,
        Err(e) => {
            let line = e.span().map(|s| line_of(text, s.start)).unwrap_or(0);
            return Err(ManifestError::Syntax {
                path: path.into(),
                line,
                message: first_line(e.message()),
            });
        }
    };
    let user: toml::Table = toml::from_str(text).map_err(|e| ManifestError::Syntax {
        path: path.into(),
        line: e.span().map(|s| line_of(text, s.start)).unwrap_or(0),
        message: first_line(e.message()),
    })?;
    let mut merged = toml::Table::try_from(defaults).expect("default configs serialise to TOML");
    merge(&mut merged, &user);
    fixup(&user, &mut merged);
    let merged_text = toml::to_string(&merged).expect("a TOML table serialises");
    match toml::from_str::<T>(&merged_text) {
        Ok(v) => Ok(v),
        Err(e) => {
            let merged_doc =
                toml::de::DeTable::parse(&merged_text).expect("serialised TOML parses");
            let mut key = Vec::new();
            if let Some(s) = e.span() {
                key_at(merged_doc.get_ref(), &s, &mut key);
            }
            let (extra_key, message) = humanise(e.message());
            if let Some(k) = extra_key {
                if key.last() != Some(&k) {
                    key.push(k);
                }
            }
            let line =
                span_of_path(user_doc.get_ref(), &key).map(|s| line_of(text, s.start)).unwrap_or(0);
            let key = if key.is_empty() {
                "(top level)".to_string()
            } else {
                key.join(".").replace(".[", "[")
            };
            Err(ManifestError::Key { path: path.into(), line, key, message })
        }
    }
}

/// Lays `user` over `base`: tables merge key by key, anything else replaces.
fn merge(base: &mut toml::Table, user: &toml::Table) {
    for (k, v) in user {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(u)) => merge(b, u),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

/// The line of the dotted `key` (`export.py.digits`; an index such as `dofs[0]` ends the
/// lookup) in the user's `text`, or of the deepest table along it present there; 0 if none.
fn key_line(text: &str, key: &str) -> usize {
    let parts: Vec<String> =
        key.split('.').take_while(|p| !p.contains('[')).map(str::to_string).collect();
    toml::de::DeTable::parse(text)
        .ok()
        .and_then(|d| span_of_path(d.get_ref(), &parts))
        .map_or(0, |s| line_of(text, s.start))
}

/// The span of the deepest key along `path` present in the user's document.
fn span_of_path(table: &toml::de::DeTable<'_>, path: &[String]) -> Option<Range<usize>> {
    let (first, rest) = path.split_first()?;
    let (k, v) = table.iter().find(|(k, _)| k.get_ref() == first)?;
    let here = k.span();
    let deeper = match (v.get_ref(), rest.first()) {
        (toml::de::DeValue::Table(t), Some(_)) => span_of_path(t, rest),
        (toml::de::DeValue::Array(a), Some(ix)) => {
            let n: usize = ix.trim_start_matches('[').trim_end_matches(']').parse().ok()?;
            let e = a.get(n)?;
            match e.get_ref() {
                toml::de::DeValue::Table(t) if rest.len() > 1 => {
                    span_of_path(t, &rest[1..]).or(Some(e.span()))
                }
                _ => Some(e.span()),
            }
        }
        _ => None,
    };
    Some(deeper.unwrap_or(here))
}

fn first_line(s: &str) -> String {
    s.lines().next().unwrap_or("").trim().to_string()
}

fn line_of(text: &str, offset: usize) -> usize {
    text.as_bytes()[..offset.min(text.len())].iter().filter(|&&b| b == b'\n').count() + 1
}

/// Pushes the path of the innermost key whose key or value span contains `span`.
fn key_at(table: &toml::de::DeTable<'_>, span: &Range<usize>, out: &mut Vec<String>) {
    for (k, v) in table.iter() {
        let (ks, vs) = (k.span(), v.span());
        let inside =
            |r: &Range<usize>| r.start <= span.start && span.start < r.end.max(r.start + 1);
        if inside(&ks) || inside(&vs) {
            out.push(k.get_ref().to_string());
            value_at(v.get_ref(), span, out);
            return;
        }
    }
    // Dotted keys and implicit tables may not carry a span over their whole body: search deeper.
    for (k, v) in table.iter() {
        let before = out.len();
        out.push(k.get_ref().to_string());
        if value_at(v.get_ref(), span, out) {
            return;
        }
        out.truncate(before);
    }
}

/// Descends into a value; true if something below it matched.
fn value_at(v: &toml::de::DeValue<'_>, span: &Range<usize>, out: &mut Vec<String>) -> bool {
    match v {
        toml::de::DeValue::Table(t) => {
            let before = out.len();
            key_at(t, span, out);
            out.len() > before
        }
        toml::de::DeValue::Array(a) => {
            for (n, e) in a.iter().enumerate() {
                let s = e.span();
                if s.start <= span.start && span.start < s.end.max(s.start + 1) {
                    out.push(format!("[{n}]"));
                    value_at(e.get_ref(), span, out);
                    return true;
                }
            }
            // Elements of an array of tables may not span their bodies: search each.
            for (n, e) in a.iter().enumerate() {
                let before = out.len();
                out.push(format!("[{n}]"));
                if value_at(e.get_ref(), span, out) {
                    return true;
                }
                out.truncate(before);
            }
            false
        }
        _ => false,
    }
}

/// Rewrites serde's message in plain words; returns a key to append (for unknown fields) and the
/// message.
fn humanise(message: &str) -> (Option<String>, String) {
    let m = first_line(message);
    if let Some(rest) = m.strip_prefix("unknown field `") {
        if let Some((name, tail)) = rest.split_once('`') {
            let expected = tail
                .trim_start_matches(", ")
                .replace("expected one of ", "")
                .replace("expected ", "");
            let msg = if expected.is_empty() {
                "unknown key".to_string()
            } else {
                format!("unknown key; expected one of {}", expected.replace('`', ""))
            };
            return (Some(name.to_string()), msg);
        }
    }
    for prefix in ["invalid type: ", "invalid value: "] {
        if let Some(rest) = m.strip_prefix(prefix) {
            if let Some((found, expected)) = rest.split_once(", expected ") {
                return (
                    None,
                    format!("expected {}, found {}", plain_expected(expected), plain_found(found)),
                );
            }
        }
    }
    if let Some(rest) = m.strip_prefix("unknown variant `") {
        if let Some((name, tail)) = rest.split_once('`') {
            let expected = tail
                .trim_start_matches(", ")
                .replace("expected one of ", "")
                .replace("expected ", "");
            return (
                None,
                format!("expected one of {}, found \"{name}\"", expected.replace('`', "\"")),
            );
        }
    }
    (None, m)
}

fn plain_expected(e: &str) -> String {
    let e = e.trim();
    match e {
        "usize" | "u64" | "u32" | "u16" | "u8" => "an integer >= 0".into(),
        "isize" | "i64" | "i32" | "i16" | "i8" => "an integer".into(),
        "f64" | "f32" => "a number".into(),
        "a boolean" => "true or false".into(),
        "a string" | "a borrowed string" => "a string".into(),
        _ if e.starts_with("struct ") || e == "a map" => "a table".into(),
        _ if e.starts_with("a sequence") || e.starts_with("a tuple") => "an array".into(),
        _ => e.to_string(),
    }
}

fn plain_found(f: &str) -> String {
    let f = f.trim();
    let unquote = |s: &str| s.trim_matches('`').to_string();
    if let Some(s) = f.strip_prefix("string ") {
        return s.to_string();
    }
    for p in ["integer ", "floating point ", "boolean "] {
        if let Some(s) = f.strip_prefix(p) {
            return unquote(s);
        }
    }
    match f {
        "map" => "a table".into(),
        "sequence" => "an array".into(),
        _ => f.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> ManifestError {
        Manifest::parse(text, Path::new("m.toml")).unwrap_err()
    }

    /// `generator.asset` names a generator config file beside the manifest: its values are
    /// the `[generator]` defaults, and the manifest's own keys still lay over them. Text parsed
    /// without a file is refused rather than read; a missing file is named.
    #[test]
    fn generator_asset_is_the_base_of_the_generator_table() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("pipelines")).unwrap();
        std::fs::create_dir(dir.path().join("data")).unwrap();
        let mut asset = GeneratorConfig::default();
        asset.surface.rings = 41;
        asset.sampling.chunk = 33;
        std::fs::write(dir.path().join("data/a.toml"), toml::to_string(&asset).unwrap()).unwrap();
        let text = "[generator]\nasset = \"../data/a.toml\"\n[generator.sampling]\nchunk = 20\n";
        let path = dir.path().join("pipelines/m.toml");
        std::fs::write(&path, text).unwrap();
        let m = Manifest::load(&path).unwrap();
        assert_eq!(m.generator.surface.rings, 41);
        assert_eq!(m.generator.sampling.chunk, 20);
        let e = Manifest::parse(text, &path).unwrap_err().to_string();
        assert!(e.contains("generator.asset"), "{e}");
        std::fs::write(&path, "[generator]\nasset = \"../data/none.toml\"\n").unwrap();
        let e = Manifest::load(&path).unwrap_err().to_string();
        assert!(e.contains("generator.asset") && e.contains("none.toml"), "{e}");
    }

    trait Key {
        fn key(&self) -> Option<&str>;
    }
    impl Key for ManifestError {
        fn key(&self) -> Option<&str> {
            match self {
                ManifestError::Key { key, .. } => Some(key),
                _ => None,
            }
        }
    }

    #[test]
    fn empty_manifest_is_all_defaults() {
        let m = Manifest::parse("", Path::new("m.toml")).unwrap();
        assert_eq!(m.to_json(), Manifest::default().to_json());
    }

    #[test]
    fn wrong_type_names_the_dotted_key() {
        let e = err("[fitter]\nhelpers = \"four\"\n");
        let s = e.to_string();
        assert_eq!(e.key(), Some("fitter.helpers"), "{s}");
        assert!(s.contains("fitter.helpers: expected an integer >= 0, found \"four\""), "{s}");
        assert!(s.starts_with("m.toml:2:"), "{s}");
    }

    #[test]
    fn negative_integer_is_out_of_range() {
        let e = err("fitter.helpers = -3\n");
        assert_eq!(e.key(), Some("fitter.helpers"), "{e}");
        assert!(e.to_string().contains("expected an integer >= 0, found -3"), "{e}");
    }

    #[test]
    fn unknown_key_is_named() {
        let e = err("[fitter]\nhelperz = 4\n");
        assert_eq!(e.key(), Some("fitter.helperz"), "{e}");
        assert!(e.to_string().contains("unknown key"), "{e}");
        let e = err("[fitterr]\n");
        assert_eq!(e.key(), Some("fitterr"), "{e}");
    }

    #[test]
    fn error_inside_an_array_of_tables_names_the_element() {
        let text = "[[generator.dofs]]\njoint = \"knee\"\nchannel = \"rotateX\"\nlower = 0.0\nupper = 10.0\nsamples = 3\n\
                    [[generator.dofs]]\njoint = \"hip\"\nchannel = \"rotateX\"\nlower = 0.0\nupper = 10.0\nsamples = -2\n";
        let e = err(text);
        assert_eq!(e.key(), Some("generator.dofs[1].samples"), "{e}");
        assert!(e.to_string().starts_with("m.toml:12:"), "{e}");
    }

    #[test]
    fn syntax_error_has_a_line() {
        match err("[fitter]\nhelpers = = 4\n") {
            ManifestError::Syntax { line, .. } => assert_eq!(line, 2),
            e => panic!("expected a syntax error, got {e}"),
        }
    }

    #[test]
    fn json_round_trip() {
        let m = Manifest::parse("[study]\nexamples = [10, 20]\n", Path::new("m.toml")).unwrap();
        let j = m.to_json();
        let back = Manifest::from_json(&j, Path::new("run.json")).unwrap();
        assert_eq!(back.to_json(), j);
    }
}
