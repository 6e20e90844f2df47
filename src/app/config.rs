//! The rig's configuration file (TOML): devices, the results store, the plant server, the
//! operator station and display units. Every command reads it; its flags override it.
//!
//! Where the file is: `--config FILE`, else `$THREADGAUGE_CONFIG`, else
//! `/etc/threadgauge/threadgauge.toml` when that exists; with none of them every entry is unset
//! and each command uses its flags and built-in defaults. Relative paths in the file are taken
//! from the file's own directory. docs/config.md describes every key.

use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// The environment variable naming the configuration file.
pub const CONFIG_ENV: &str = "THREADGAUGE_CONFIG";
/// The configuration file used when neither `--config` nor `$THREADGAUGE_CONFIG` names one.
pub const DEFAULT_CONFIG: &str = "/etc/threadgauge/threadgauge.toml";
/// The operator station's address when none is configured (loopback only).
pub const DEFAULT_BIND: &str = "127.0.0.1:8470";
/// The shortest token accepted for a station reachable off loopback.
pub const MIN_TOKEN_LEN: usize = 16;

/// Why a configuration file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("config file {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not the expected TOML (names the key, line and column).
    #[error("config file {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What the TOML parser found, with the key and position.
        message: String,
    },
    /// An entry has a value that cannot be used.
    #[error("config file {path}: {key}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The key, as `section.key`.
        key: String,
        /// What is wrong and what was expected.
        message: String,
    },
}

/// Units lengths are shown in (the store and the JSON results keep millimetres).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Units {
    /// Millimetres (and mm/m for taper).
    #[default]
    Mm,
    /// Inches (and in/in on diameter for taper, as API 5B states it).
    Inch,
}

/// `[devices]`: what the rig is made of.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Devices {
    /// Rig description (hw/rigs/*.toml).
    pub rig: Option<PathBuf>,
    /// Calibration file (calib.json).
    pub calibration: Option<PathBuf>,
    /// Camera id (`sim`, `genicam:...`, `v4l2:/dev/video0`, `replay:DIR`).
    pub camera: Option<String>,
    /// Laser controller's serial port, or `emulator`.
    pub laser: Option<String>,
    /// Stage id (`sim`, `tgc:PORT`, `grbl:PORT`).
    pub stage: Option<String>,
    /// Thread form inspected when an order does not name one (`api-10rd`, `api-8rd`, `buttress`).
    pub thread: Option<String>,
}

/// `[store]`: the rig's results store.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoreConfig {
    /// The SQLite database file.
    pub db: Option<PathBuf>,
    /// Hours a passed setting-ring or master verification stays in force.
    pub verification_interval_h: Option<f64>,
}

/// `[plant]`: the plant's PostgreSQL server the rig pushes finished inspections to.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// `postgresql://user[:password]@host[:port]/database`.
    pub url: Option<String>,
}

/// `[station]`: the browser operator station (`serve`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationConfig {
    /// Address and port to listen on (loopback unless a token is set).
    pub bind: Option<String>,
    /// The operator role's token: required on every request when `bind` is not loopback.
    pub token: Option<String>,
    /// The engineer role's token (tolerances, calibrations, overrides).
    pub engineer_token: Option<String>,
}

/// The file's contents, every entry optional.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    /// Display units.
    #[serde(default)]
    pub units: Units,
    /// `[devices]`.
    #[serde(default)]
    pub devices: Devices,
    /// `[store]`.
    #[serde(default)]
    pub store: StoreConfig,
    /// `[plant]`.
    #[serde(default)]
    pub plant: PlantConfig,
    /// `[station]`.
    #[serde(default)]
    pub station: StationConfig,
}

/// The configuration in force: the file's entries (paths made absolute) and where they came from.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Config {
    /// The file read, or None when no file applies.
    pub path: Option<PathBuf>,
    /// Its entries.
    #[serde(flatten)]
    pub file: ConfigFile,
}

/// Which file applies: `flag`, else `$THREADGAUGE_CONFIG`, else the default file if it exists.
pub fn config_path(flag: Option<&Path>) -> Option<PathBuf> {
    if let Some(p) = flag {
        return Some(p.to_path_buf());
    }
    if let Some(v) = std::env::var_os(CONFIG_ENV).filter(|v| !v.is_empty()) {
        return Some(PathBuf::from(v));
    }
    let d = Path::new(DEFAULT_CONFIG);
    d.exists().then(|| d.to_path_buf())
}

/// Loads the configuration that applies (see [`config_path`]); no file gives the empty one.
pub fn load(flag: Option<&Path>) -> Result<Config, ConfigError> {
    match config_path(flag) {
        Some(p) => load_file(&p),
        None => Ok(Config::default()),
    }
}

/// Reads and checks the syntax and values of one configuration file (not the devices).
pub fn load_file(path: &Path) -> Result<Config, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, path)
}

/// Parses configuration text; `path` names it in errors and anchors relative paths.
pub fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
    let mut file: ConfigFile = toml::from_str(text).map_err(|e| ConfigError::Parse {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().replace('\n', " "),
    })?;
    let base = path.parent().unwrap_or(Path::new("."));
    for p in [
        &mut file.devices.rig,
        &mut file.devices.calibration,
        &mut file.store.db,
    ]
    .into_iter()
    .flatten()
    {
        if p.is_relative() {
            *p = base.join(&*p);
        }
    }
    let cfg = Config {
        path: Some(path.to_path_buf()),
        file,
    };
    cfg.check_values()?;
    Ok(cfg)
}

impl Config {
    fn invalid(&self, key: &str, message: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            path: self.path.clone().unwrap_or_default(),
            key: key.to_string(),
            message: message.into(),
        }
    }

    /// Checks every value that can be checked without opening a device or a file.
    fn check_values(&self) -> Result<(), ConfigError> {
        let f = &self.file;
        let empty = |key: &str, v: &Option<String>| match v {
            Some(s) if s.trim().is_empty() => Err(self.invalid(key, "is empty")),
            _ => Ok(()),
        };
        empty("devices.camera", &f.devices.camera)?;
        empty("devices.laser", &f.devices.laser)?;
        empty("devices.stage", &f.devices.stage)?;
        empty("plant.url", &f.plant.url)?;
        if let Some(t) = &f.devices.thread {
            crate::thread::spec::ThreadForm::parse(t)
                .map_err(|e| self.invalid("devices.thread", e.to_string()))?;
        }
        if let Some(h) = f.store.verification_interval_h {
            if !(h.is_finite() && h > 0.0 && h <= 24.0 * 31.0) {
                return Err(self.invalid(
                    "store.verification_interval_h",
                    format!("{h}: expected hours in (0, 744]"),
                ));
            }
        }
        if let Some(u) = &f.plant.url {
            if !(u.starts_with("postgresql://") || u.starts_with("postgres://")) {
                return Err(self.invalid(
                    "plant.url",
                    "expected postgresql://user@host[:port]/database",
                ));
            }
        }
        let addr = self.bind_addr()?;
        for (key, tok) in [
            ("station.token", &f.station.token),
            ("station.engineer_token", &f.station.engineer_token),
        ] {
            if let Some(t) = tok {
                if t.len() < MIN_TOKEN_LEN || t.chars().any(|c| c.is_whitespace() || c.is_control())
                {
                    return Err(self.invalid(
                        key,
                        format!("expected at least {MIN_TOKEN_LEN} characters, no spaces"),
                    ));
                }
            }
        }
        if let (Some(a), Some(b)) = (&f.station.token, &f.station.engineer_token) {
            if a == b {
                return Err(self.invalid(
                    "station.engineer_token",
                    "is the same as station.token: the roles need different tokens",
                ));
            }
        }
        if !addr.ip().is_loopback() && f.station.token.is_none() {
            return Err(self.invalid(
                "station.token",
                format!("station.bind {addr} is not loopback: a token is required"),
            ));
        }
        Ok(())
    }

    /// The station's listening address: `station.bind`, else [`DEFAULT_BIND`].
    pub fn bind_addr(&self) -> Result<SocketAddr, ConfigError> {
        let text = self.file.station.bind.as_deref().unwrap_or(DEFAULT_BIND);
        text.parse().map_err(|_| {
            self.invalid(
                "station.bind",
                format!("{text:?}: expected ADDRESS:PORT, e.g. 127.0.0.1:8470"),
            )
        })
    }

    /// `flag`, else the file's entry (for a path).
    pub fn path_or(flag: Option<&Path>, entry: &Option<PathBuf>) -> Option<PathBuf> {
        flag.map(Path::to_path_buf).or_else(|| entry.clone())
    }

    /// The rig file: `flag`, else `devices.rig`.
    pub fn rig(&self, flag: Option<&Path>) -> Option<PathBuf> {
        Self::path_or(flag, &self.file.devices.rig)
    }

    /// The calibration file: `flag`, else `devices.calibration`.
    pub fn calibration(&self, flag: Option<&Path>) -> Option<PathBuf> {
        Self::path_or(flag, &self.file.devices.calibration)
    }

    /// A device id: `flag`, else the entry.
    pub fn device(flag: Option<&str>, entry: &Option<String>) -> Option<String> {
        flag.map(str::to_string).or_else(|| entry.clone())
    }

    /// The database: `flag`, else `$THREADGAUGE_DB`, else `store.db`.
    pub fn db(&self, flag: Option<&Path>) -> Option<PathBuf> {
        crate::store::db_path(flag).or_else(|| self.file.store.db.clone())
    }

    /// The plant server's URL: `flag`, else `$THREADGAUGE_PLANT_URL`, else `plant.url`.
    pub fn plant_url(&self, flag: Option<&str>) -> Option<String> {
        flag.map(str::to_string)
            .or_else(|| {
                std::env::var(PLANT_URL_ENV)
                    .ok()
                    .filter(|v| !v.trim().is_empty())
            })
            .or_else(|| self.file.plant.url.clone())
    }
}

/// The environment variable naming the plant server's URL.
pub use crate::store::sync::PLANT_URL_ENV;

/// One finding of `config check`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckItem {
    /// The key checked (`devices.rig`, ...).
    pub key: String,
    /// True if it can be used.
    pub ok: bool,
    /// What was found (the value, or what is wrong and what was expected).
    pub detail: String,
}

/// The result of `config check`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    /// Version of this JSON layout.
    pub format_version: u32,
    /// The file checked (None: no file applies, every entry unset).
    pub path: Option<PathBuf>,
    /// One finding per entry that is set (and the station's address).
    pub items: Vec<CheckItem>,
    /// True if every finding is ok.
    pub ok: bool,
}

impl CheckReport {
    /// The findings as text, one per line.
    pub fn text(&self) -> String {
        let mut s = match &self.path {
            Some(p) => format!("config {}\n", p.display()),
            None => "no config file (--config, $THREADGAUGE_CONFIG or /etc/threadgauge/threadgauge.toml): built-in defaults\n".to_string(),
        };
        for i in &self.items {
            s.push_str(&format!(
                "  {} {:<32} {}\n",
                if i.ok { "ok  " } else { "FAIL" },
                i.key,
                i.detail
            ));
        }
        s.push_str(if self.ok {
            "config OK"
        } else {
            "config has errors"
        });
        s
    }
}

/// Checks the configuration's entries against the machine: files load, devices are known,
/// the database opens (read-only: nothing is created or migrated), the address parses.
pub fn check(cfg: &Config) -> CheckReport {
    let mut items = Vec::new();
    let mut push = |key: &str, r: Result<String, String>| {
        let (ok, detail) = match r {
            Ok(d) => (true, d),
            Err(d) => (false, d),
        };
        items.push(CheckItem {
            key: key.to_string(),
            ok,
            detail,
        });
    };
    let d = &cfg.file.devices;
    if let Some(rig) = &d.rig {
        push(
            "devices.rig",
            crate::optics::load_rig(rig)
                .map(|r| format!("{} (rig {:?})", rig.display(), r.name))
                .map_err(|e| e.to_string()),
        );
    }
    if let Some(c) = &d.calibration {
        push(
            "devices.calibration",
            crate::base::calibration::Calibration::load(c)
                .map(|_| c.display().to_string())
                .map_err(|e| e.to_string()),
        );
    }
    if let Some(cam) = &d.camera {
        let prefix = cam.split_once(':').map_or(cam.as_str(), |(p, _)| p);
        let known = ["sim", "genicam", "v4l2", "replay", "fake"];
        push(
            "devices.camera",
            if known.contains(&prefix) {
                Ok(cam.clone())
            } else {
                Err(format!(
                    "{cam:?}: unknown backend {prefix:?}, expected one of {}",
                    known.join(", ")
                ))
            },
        );
    }
    if let Some(l) = &d.laser {
        push(
            "devices.laser",
            if l == "emulator" || Path::new(l).exists() {
                Ok(l.clone())
            } else {
                Err(format!("{l}: no such serial port (or `emulator`)"))
            },
        );
    }
    if let Some(s) = &d.stage {
        let prefix = s.split_once(':').map_or(s.as_str(), |(p, _)| p);
        let port = s.split_once(':').map(|(_, r)| r);
        push(
            "devices.stage",
            match (prefix, port) {
                ("sim", _) => Ok(s.clone()),
                ("tgc" | "grbl", Some(p)) if Path::new(p).exists() => Ok(s.clone()),
                ("tgc" | "grbl", Some(p)) => Err(format!("{s}: no such serial port {p}")),
                _ => Err(format!("{s:?}: expected sim, tgc:PORT or grbl:PORT")),
            },
        );
    }
    if let Some(t) = &d.thread {
        push("devices.thread", Ok(t.clone()));
    }
    if let Some(db) = &cfg.file.store.db {
        push("store.db", check_db(db));
    }
    if let Some(h) = cfg.file.store.verification_interval_h {
        push("store.verification_interval_h", Ok(format!("{h} h")));
    }
    if let Some(u) = &cfg.file.plant.url {
        push("plant.url", Ok(crate::store::sync::redact(u)));
    }
    push(
        "station.bind",
        cfg.bind_addr()
            .map(|a| {
                format!(
                    "{a}{}",
                    if a.ip().is_loopback() {
                        " (loopback)"
                    } else {
                        " (token required)"
                    }
                )
            })
            .map_err(|e| e.to_string()),
    );
    let ok = items.iter().all(|i| i.ok);
    CheckReport {
        format_version: 1,
        path: cfg.path.clone(),
        items,
        ok,
    }
}

fn check_db(db: &Path) -> Result<String, String> {
    if db.exists() {
        crate::store::probe(db)
            .map(|v| format!("{} (schema version {v})", db.display()))
            .map_err(|e| e.to_string())
    } else {
        let dir = db.parent().filter(|p| !p.as_os_str().is_empty());
        match dir {
            Some(d) if !d.is_dir() => Err(format!(
                "{}: its directory {} does not exist",
                db.display(),
                d.display()
            )),
            _ => Ok(format!("{} (created on first use)", db.display())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("/etc/tg/threadgauge.toml")
    }

    #[test]
    fn an_empty_file_is_every_default() {
        let c = parse("", p()).unwrap();
        assert_eq!(c.file, ConfigFile::default());
        assert_eq!(c.bind_addr().unwrap().to_string(), DEFAULT_BIND);
    }

    #[test]
    fn relative_paths_are_taken_from_the_file_and_flags_override() {
        let c = parse(
            "units = \"inch\"\n[devices]\nrig = \"rig.toml\"\ncalibration = \"/abs/calib.json\"\n[store]\ndb = \"data/tg.db\"\n",
            p(),
        )
        .unwrap();
        assert_eq!(c.file.units, Units::Inch);
        assert_eq!(c.rig(None).unwrap(), PathBuf::from("/etc/tg/rig.toml"));
        assert_eq!(
            c.calibration(None).unwrap(),
            PathBuf::from("/abs/calib.json")
        );
        assert_eq!(
            c.rig(Some(Path::new("other.toml"))).unwrap(),
            PathBuf::from("other.toml")
        );
        assert_eq!(
            c.file.store.db.as_deref(),
            Some(Path::new("/etc/tg/data/tg.db"))
        );
    }

    #[test]
    fn errors_name_the_key_and_what_was_expected() {
        let e = parse("[devices]\nrgi = \"x\"\n", p())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("/etc/tg/threadgauge.toml") && e.contains("rgi"),
            "{e}"
        );
        let e = parse("[station]\nbind = \"0.0.0.0:80\"\n", p())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("station.token") && e.contains("not loopback"),
            "{e}"
        );
        let e = parse("[station]\nbind = \"localhost\"\n", p())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("station.bind") && e.contains("ADDRESS:PORT"),
            "{e}"
        );
        let e = parse("[station]\ntoken = \"short\"\n", p())
            .unwrap_err()
            .to_string();
        assert!(e.contains("station.token") && e.contains("16"), "{e}");
        let e = parse("[plant]\nurl = \"mysql://x\"\n", p())
            .unwrap_err()
            .to_string();
        assert!(e.contains("plant.url"), "{e}");
        let e = parse("[devices]\nthread = \"api-11rd\"\n", p())
            .unwrap_err()
            .to_string();
        assert!(e.contains("devices.thread"), "{e}");
        let e = parse("[store]\nverification_interval_h = -1\n", p())
            .unwrap_err()
            .to_string();
        assert!(e.contains("verification_interval_h"), "{e}");
        let e = parse("units = \"furlong\"\n", p()).unwrap_err().to_string();
        assert!(e.contains("units") || e.contains("furlong"), "{e}");
    }

    #[test]
    fn an_open_station_needs_distinct_tokens() {
        let ok = parse(
            "[station]\nbind = \"0.0.0.0:8470\"\ntoken = \"operator-token-0123\"\nengineer_token = \"engineer-token-0123\"\n",
            p(),
        )
        .unwrap();
        assert!(!ok.bind_addr().unwrap().ip().is_loopback());
        let e = parse(
            "[station]\ntoken = \"operator-token-0123\"\nengineer_token = \"operator-token-0123\"\n",
            p(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("different tokens"), "{e}");
    }
}
