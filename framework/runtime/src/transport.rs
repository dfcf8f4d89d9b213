//! Zenoh session settings: hermetic by default (peer mode, no multicast scouting, no listener),
//! with everything else passed through from the graph's `[zenoh.<machine>]` table or a Zenoh
//! JSON5 file.

use std::path::Path;

use segflow::graph::tls::{self, TlsFiles};

/// Builds the session configuration of `machine`.
///
/// `table` is `[zenoh.<machine>]`: `mode`, `listen` and `connect` (lists of endpoints) are
/// shorthands, and so is `tls = { dir = "certs" }` (mutual TLS with the certificates
/// `segflow certs` wrote for this machine, see [`segflow::graph::tls`]); any other key is a
/// Zenoh configuration path (`transport/auth/usrpwd` written as nested TOML tables) inserted
/// unchanged. A `file`, when given, replaces the defaults and the table is applied on top of it.
pub fn session_config(
    machine: &str,
    table: &toml::Table,
    file: Option<&Path>,
) -> anyhow::Result<zenoh::Config> {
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
    if let Some(files) = tls::shorthand(machine, table).map_err(anyhow::Error::msg)? {
        for (key, json) in tls_settings(machine, &files)? {
            insert(&mut config, &key, &json)?;
        }
    }
    let mut leaves = Vec::new();
    flatten("", table, &mut leaves);
    for (path, value) in leaves
        .into_iter()
        .filter(|(p, _)| p.split('/').next() != Some(tls::KEY))
    {
        let path = match path.as_str() {
            "listen" | "connect" if value.is_array() => format!("{path}/endpoints"),
            _ => path,
        };
        insert(&mut config, &path, &serde_json::to_string(value)?)?;
    }
    Ok(config)
}

/// Zenoh's settings for mutual TLS with `files`: both ends of every `tls/` link show the
/// machine's certificate and accept only a peer whose certificate the graph's authority signed.
fn tls_settings(machine: &str, files: &TlsFiles) -> anyhow::Result<Vec<(String, String)>> {
    for (what, path) in files.each() {
        if !path.is_file() {
            anyhow::bail!(
                "[zenoh.{machine}] `tls`: the {what} {} does not exist (`segflow certs GRAPH --out DIR` writes it; copy the folder {} to this machine)",
                path.display(),
                files.folder().display()
            );
        }
    }
    let path = |p: &Path| serde_json::to_string(&p.display().to_string());
    let link = "transport/link/tls";
    Ok(vec![
        (format!("{link}/root_ca_certificate"), path(&files.ca)?),
        (format!("{link}/listen_certificate"), path(&files.cert)?),
        (format!("{link}/listen_private_key"), path(&files.key)?),
        (format!("{link}/connect_certificate"), path(&files.cert)?),
        (format!("{link}/connect_private_key"), path(&files.key)?),
        (format!("{link}/enable_mtls"), "true".to_owned()),
    ])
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

#[cfg(test)]
mod tests {
    use super::*;

    /// `[zenoh.lab]` with `tls = { dir = DIR }`.
    fn with_tls(dir: &Path) -> toml::Table {
        format!(
            "listen = [\"tls/127.0.0.1:7447\"]\ntls = {{ dir = {:?} }}\n",
            dir.display().to_string()
        )
        .parse()
        .expect("valid TOML")
    }

    #[test]
    fn the_tls_shorthand_sets_mutual_tls_with_the_machines_files() {
        let dir = tempfile::tempdir().unwrap();
        let files = TlsFiles::in_dir(dir.path(), "lab");
        std::fs::create_dir_all(files.folder()).unwrap();
        for (_, path) in files.each() {
            std::fs::write(path, "x").unwrap();
        }
        let config = session_config("lab", &with_tls(dir.path()), None).expect("valid");
        let get = |key: &str| {
            config
                .get_json(&format!("transport/link/tls/{key}"))
                .unwrap()
        };
        let quoted = |p: &Path| format!("{:?}", p.display().to_string());
        assert_eq!(get("enable_mtls"), "true");
        assert_eq!(get("root_ca_certificate"), quoted(&files.ca));
        assert_eq!(get("listen_certificate"), quoted(&files.cert));
        assert_eq!(get("connect_private_key"), quoted(&files.key));
        assert_eq!(
            config.get_json("listen/endpoints").unwrap(),
            r#"["tls/127.0.0.1:7447"]"#
        );
    }

    #[test]
    fn a_missing_certificate_file_is_named_with_its_machine() {
        let dir = tempfile::tempdir().unwrap();
        let files = TlsFiles::in_dir(dir.path(), "lab");
        std::fs::create_dir_all(files.folder()).unwrap();
        std::fs::write(&files.ca, "x").unwrap();
        let error = session_config("lab", &with_tls(dir.path()), None)
            .expect_err("no certificate")
            .to_string();
        assert_eq!(
            error,
            format!(
                "[zenoh.lab] `tls`: the certificate {} does not exist (`segflow certs GRAPH \
                 --out DIR` writes it; copy the folder {} to this machine)",
                files.cert.display(),
                files.folder().display()
            )
        );
        let bad: toml::Table = "tls = { folder = \"certs\" }".parse().unwrap();
        assert_eq!(
            session_config("lab", &bad, None)
                .expect_err("malformed")
                .to_string(),
            "[zenoh.lab] `tls` has an unknown key `folder`; it takes only `dir`"
        );
    }
}
