//! Zenoh session settings: hermetic by default (peer mode, no multicast scouting, no listener),
//! with everything else passed through from the graph's `[zenoh.<machine>]` table or a Zenoh
//! JSON5 file.

use std::path::Path;

/// Builds the session configuration of one machine.
///
/// `table` is `[zenoh.<machine>]`: `mode`, `listen` and `connect` (lists of endpoints) are
/// shorthands; any other key is a Zenoh configuration path (`transport/auth/usrpwd` written as
/// nested TOML tables) inserted unchanged. A `file`, when given, replaces the defaults and the
/// table is applied on top of it.
pub fn session_config(table: &toml::Table, file: Option<&Path>) -> anyhow::Result<zenoh::Config> {
    let mut config = match file {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| {
            anyhow::anyhow!("cannot load Zenoh configuration {}: {e}", path.display())
        })?,
        None => {
            let mut c = zenoh::Config::default();
            insert(&mut c, "mode", "\"peer\"")?;
            insert(&mut c, "scouting/multicast/enabled", "false")?;
            insert(&mut c, "listen/endpoints", "[]")?;
            insert(&mut c, "connect/endpoints", "[]")?;
            // The runtime waits for the nodes it needs itself (liveliness), with its own
            // timeout and message; opening the session need not wait for peers.
            insert(&mut c, "open/return_conditions/connect_scouted", "false")?;
            c
        }
    };
    let mut leaves = Vec::new();
    flatten("", table, &mut leaves);
    for (path, value) in leaves {
        let path = match path.as_str() {
            "listen" | "connect" if value.is_array() => format!("{path}/endpoints"),
            _ => path,
        };
        insert(&mut config, &path, &serde_json::to_string(value)?)?;
    }
    Ok(config)
}

/// Adds `endpoint` to the endpoints `config` listens on.
pub fn add_listener(config: &mut zenoh::Config, endpoint: &str) -> anyhow::Result<()> {
    let current = config
        .get_json("listen/endpoints")
        .map_err(|e| anyhow::anyhow!("cannot read the Zenoh listen endpoints: {e}"))?;
    let mut endpoints: serde_json::Value = serde_json::from_str(&current)?;
    match &mut endpoints {
        serde_json::Value::Array(list) => list.push(endpoint.into()),
        // Per-mode endpoints (`{ peer: [...], router: [...] }`): add to every mode.
        serde_json::Value::Object(modes) => {
            for list in modes.values_mut().filter_map(|v| v.as_array_mut()) {
                list.push(endpoint.into());
            }
        }
        other => anyhow::bail!("unexpected Zenoh listen endpoints {other}"),
    }
    insert(config, "listen/endpoints", &endpoints.to_string())
}

/// Nested tables become `a/b/c` paths so that each setting replaces only itself.
fn flatten<'a>(prefix: &str, table: &'a toml::Table, out: &mut Vec<(String, &'a toml::Value)>) {
    for (key, value) in table {
        let path = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}/{key}")
        };
        match value {
            toml::Value::Table(t) => flatten(&path, t, out),
            leaf => out.push((path, leaf)),
        }
    }
}

fn insert(config: &mut zenoh::Config, key: &str, json: &str) -> anyhow::Result<()> {
    config
        .insert_json5(key, json)
        .map_err(|e| anyhow::anyhow!("Zenoh refused `{key}` = {json}: {e}"))
}
