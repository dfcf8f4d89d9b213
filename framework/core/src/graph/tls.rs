//! The `tls = { dir = "certs" }` shorthand of a `[zenoh.<machine>]` table: mutual TLS between
//! the graph's machines, with the certificate authority and the per-machine certificates that
//! `segflow certs` writes. A plain `tcp/` listener takes any peer on the network; a `tls/` one
//! with these settings takes only a peer holding a certificate of the graph's authority.
//!
//! `segflow certs GRAPH --out certs` writes `certs/<machine>/ca.pem`, `cert.pem` and `key.pem`
//! for every machine; the shorthand reads the folder of the machine whose table holds it.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use super::links::{Endpoints, endpoint_parts, reaches};
use super::spec::SpanMap;
use crate::diagnostic::Diagnostic;

/// The key of the shorthand in a `[zenoh.<machine>]` table.
pub const KEY: &str = "tls";

/// What the shorthand looks like, for messages.
pub const EXAMPLE: &str = "tls = { dir = \"certs\" }";

/// The certificate files of one machine.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// The graph's certificate authority: a peer is accepted if its certificate is signed by it.
    pub ca: PathBuf,
    /// The machine's own certificate, shown to the peers it connects to and that connect to it.
    pub cert: PathBuf,
    /// The machine's private key (secret: `segflow certs` writes it readable by its owner only).
    pub key: PathBuf,
}

impl TlsFiles {
    /// The files of `machine` under `dir`, as `segflow certs` lays them out.
    pub fn in_dir(dir: &Path, machine: &str) -> Self {
        let folder = dir.join(machine);
        TlsFiles {
            ca: folder.join("ca.pem"),
            cert: folder.join("cert.pem"),
            key: folder.join("key.pem"),
        }
    }

    /// The machine's folder.
    pub fn folder(&self) -> &Path {
        self.cert.parent().unwrap_or(Path::new("."))
    }

    /// Each file with what it is, for messages.
    pub fn each(&self) -> [(&'static str, &Path); 3] {
        [
            ("certificate authority", &self.ca),
            ("certificate", &self.cert),
            ("private key", &self.key),
        ]
    }
}

/// The files the shorthand of `machine` names: `None` when its table has no `tls`, an error
/// saying what is wrong when the shorthand is malformed.
pub fn shorthand(machine: &str, table: &toml::Table) -> Result<Option<TlsFiles>, String> {
    let Some(value) = table.get(KEY) else {
        return Ok(None);
    };
    let bad = |what: &str| format!("[zenoh.{machine}] `{KEY}` {what}");
    let toml::Value::Table(tls) = value else {
        return Err(bad(&format!("must be a table, found {}", value.type_str())));
    };
    if let Some(other) = tls.keys().find(|k| *k != "dir") {
        return Err(bad(&format!(
            "has an unknown key `{other}`; it takes only `dir`"
        )));
    }
    match tls.get("dir") {
        Some(toml::Value::String(dir)) if !dir.is_empty() => {
            Ok(Some(TlsFiles::in_dir(Path::new(dir), machine)))
        }
        Some(other) => Err(bad(&format!("`dir` must be a folder name, found {other}"))),
        None => Err(bad("lacks `dir`, the folder `segflow certs` wrote")),
    }
}

/// The names a machine's certificate must carry: peers that connect to `tls/<host>:<port>`
/// check that the certificate they are shown names `<host>`. They are the machine's name, the
/// addresses it listens on, and the addresses the other machines connect to it by.
pub fn server_names(zenoh: &toml::Table, machine: &str) -> Vec<String> {
    let endpoints = |m: &str| Endpoints::of(zenoh.get(m).and_then(toml::Value::as_table));
    let own = endpoints(machine);
    let mut names = BTreeSet::from([machine.to_owned()]);
    let mut add = |endpoint: &str| {
        if let Some((_, host, _)) = endpoint_parts(endpoint)
            && !["0.0.0.0", "::"].contains(&host.as_str())
        {
            names.insert(host);
        }
    };
    own.listen.iter().for_each(|l| add(l));
    for other in zenoh.keys().filter(|m| *m != machine) {
        for c in endpoints(other).connect {
            if own.listen.iter().any(|l| reaches(&c, l)) {
                add(&c);
            }
        }
    }
    names.into_iter().collect()
}

/// Checks every machine's shorthand, that a machine with it uses only `tls/` endpoints and
/// one with `tls/` endpoints has certificates, and that the certificate files exist. A
/// machine whose folder is absent is taken to keep its files on its own computer (each gets
/// only its own folder), but the files of at least one machine must be found here.
pub(crate) fn check_tls(zenoh: &toml::Table, spans: &SpanMap, diags: &mut Vec<Diagnostic>) {
    let mut absent = Vec::new();
    let mut found = false;
    for (machine, value) in zenoh {
        let Some(table) = value.as_table() else {
            continue;
        };
        let at = format!("zenoh.{machine}.{KEY}");
        let endpoints = Endpoints::of(Some(table));
        let all = endpoints.listen.iter().chain(&endpoints.connect);
        match shorthand(machine, table) {
            Err(message) => diags.push(
                Diagnostic::new(message, spans.value(&at))
                    .expected(format!("{EXAMPLE}, the folder `segflow certs` wrote")),
            ),
            Ok(None) => {
                let manual = table
                    .get("transport")
                    .and_then(|t| t.get("link"))
                    .and_then(|l| l.get("tls"))
                    .is_some();
                if let Some(e) = all.clone().find(|e| e.starts_with("tls/"))
                    && !manual
                {
                    diags.push(
                        Diagnostic::new(
                            format!("[zenoh.{machine}] uses `{e}` but has no certificates"),
                            spans.key(&format!("zenoh.{machine}")),
                        )
                        .expected(format!("`{EXAMPLE}` in [zenoh.{machine}]"))
                        .help(
                            "`segflow certs GRAPH --out certs` writes every machine's certificates",
                        ),
                    );
                }
            }
            Ok(Some(files)) => {
                for e in all.filter(|e| !e.starts_with("tls/")) {
                    diags.push(
                        Diagnostic::new(
                            format!(
                                "[zenoh.{machine}] has `{KEY}` but also `{e}`, which takes \
                                 peers without a certificate"
                            ),
                            spans.key(&format!("zenoh.{machine}")),
                        )
                        .expected("only `tls/` endpoints beside `tls`")
                        .help(format!(
                            "write it `tls/{}`",
                            e.split_once('/').map_or(e.as_str(), |(_, rest)| rest)
                        )),
                    );
                }
                if !files.folder().is_dir() {
                    absent.push((machine, files));
                    continue;
                }
                found = true;
                for (what, path) in files.each().into_iter().filter(|(_, p)| !p.is_file()) {
                    diags.push(
                        Diagnostic::new(
                            format!(
                                "[zenoh.{machine}] `{KEY}`: the {what} {} does not exist",
                                path.display()
                            ),
                            spans.value(&at),
                        )
                        .expected(format!(
                            "the files `segflow certs` writes in {}",
                            files.folder().display()
                        )),
                    );
                }
            }
        }
    }
    if !found && let Some((machine, files)) = absent.first() {
        let folders: Vec<String> = absent
            .iter()
            .map(|(_, f)| f.folder().display().to_string())
            .collect();
        diags.push(
            Diagnostic::new(
                format!(
                    "no machine's certificates are here: {} not found",
                    folders.join(", ")
                ),
                spans.value(&format!("zenoh.{machine}.{KEY}")),
            )
            .expected(format!(
                "at least this machine's folder, e.g. {}",
                files.folder().display()
            ))
            .help("`segflow certs GRAPH --out DIR` writes them; copy each machine's folder to it"),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> toml::Table {
        text.parse().expect("valid TOML")
    }

    #[test]
    fn the_shorthand_names_the_machines_folder_or_says_what_is_wrong() {
        let files = shorthand("lab", &table("tls = { dir = \"certs\" }"))
            .expect("valid")
            .expect("present");
        assert_eq!(files.key, Path::new("certs/lab/key.pem"));
        assert_eq!(files.folder(), Path::new("certs/lab"));
        assert_eq!(shorthand("lab", &table("mode = \"peer\"")), Ok(None));
        let error = |text: &str| shorthand("lab", &table(text)).expect_err("malformed");
        assert_eq!(
            error("tls = \"certs\""),
            "[zenoh.lab] `tls` must be a table, found string"
        );
        assert_eq!(
            error("tls = { dir = \"certs\", ca = \"x\" }"),
            "[zenoh.lab] `tls` has an unknown key `ca`; it takes only `dir`"
        );
        assert_eq!(
            error("tls = { dir = 3 }"),
            "[zenoh.lab] `tls` `dir` must be a folder name, found 3"
        );
        assert_eq!(
            error("tls = {}"),
            "[zenoh.lab] `tls` lacks `dir`, the folder `segflow certs` wrote"
        );
    }

    /// The messages of [`check_tls`] over `zenoh`, run in `dir` (a relative `dir = "certs"`
    /// in the tables is made absolute first).
    fn problems(dir: &Path, zenoh: &str) -> Vec<String> {
        let certs = dir.join("certs").display().to_string();
        let zenoh = table(&zenoh.replace("\"certs\"", &format!("{certs:?}")));
        let mut diags = Vec::new();
        check_tls(&zenoh, &SpanMap::default(), &mut diags);
        let sources = crate::diagnostic::Sources::default();
        diags
            .iter()
            .map(|d| d.plain(&sources).replace(&certs, "certs"))
            .collect()
    }

    /// Writes `files` (certs/<machine>/<file>) under `dir`.
    fn write(dir: &Path, files: &[&str]) {
        for f in files {
            let path = dir.join("certs").join(f);
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(path, "x").unwrap();
        }
    }

    const TWO: &str = "[lab]\nlisten = [\"tls/0.0.0.0:7447\"]\ntls = { dir = \"certs\" }\n\
                       [analysis]\nconnect = [\"tls/10.0.0.2:7447\"]\ntls = { dir = \"certs\" }\n";

    #[test]
    fn check_finds_each_machines_files_or_says_which_is_missing() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(
            problems(dir.path(), TWO),
            [
                "no machine's certificates are here: certs/analysis, certs/lab not found \
              (expected at least this machine's folder, e.g. certs/analysis); \
              `segflow certs GRAPH --out DIR` writes them; copy each machine's folder to it"
            ]
        );
        // Only the lab's folder, as on the lab's computer: the other machine's is elsewhere.
        write(dir.path(), &["lab/ca.pem", "lab/cert.pem"]);
        assert_eq!(
            problems(dir.path(), TWO),
            [
                "[zenoh.lab] `tls`: the private key certs/lab/key.pem does not exist \
              (expected the files `segflow certs` writes in certs/lab)"
            ]
        );
        write(dir.path(), &["lab/key.pem"]);
        assert!(problems(dir.path(), TWO).is_empty());
    }

    #[test]
    fn check_refuses_plain_endpoints_beside_tls_and_tls_endpoints_without_certificates() {
        let dir = tempfile::tempdir().unwrap();
        for machine in ["lab", "analysis"] {
            write(
                dir.path(),
                &[
                    &format!("{machine}/ca.pem"),
                    &format!("{machine}/cert.pem"),
                    &format!("{machine}/key.pem"),
                ],
            );
        }
        // Zenoh's own TLS settings, written out, are taken as they are.
        let manual = TWO.replace(
            "tls = { dir = \"certs\" }\n[analysis]",
            "transport.link.tls = { enable_mtls = true }\n[analysis]",
        );
        assert!(problems(dir.path(), &manual).is_empty());
        let text = TWO.replace(
            "listen = [\"tls/0.0.0.0:7447\"]",
            "listen = [\"tcp/0.0.0.0:7447\"]",
        );
        assert_eq!(
            problems(dir.path(), &text),
            [
                "[zenoh.lab] has `tls` but also `tcp/0.0.0.0:7447`, which takes peers without a \
              certificate (expected only `tls/` endpoints beside `tls`); write it \
              `tls/0.0.0.0:7447`"
            ]
        );
        let text = TWO.replace(
            "connect = [\"tls/10.0.0.2:7447\"]\ntls = { dir = \"certs\" }",
            "connect = [\"tls/10.0.0.2:7447\"]",
        );
        assert_eq!(
            problems(dir.path(), &text),
            [
                "[zenoh.analysis] uses `tls/10.0.0.2:7447` but has no certificates (expected \
              `tls = { dir = \"certs\" }` in [zenoh.analysis]); `segflow certs GRAPH --out \
              certs` writes every machine's certificates"
            ]
        );
        let text = TWO.replace(
            "tls = { dir = \"certs\" }\n[analysis]",
            "tls = \"certs\"\n[analysis]",
        );
        assert_eq!(
            problems(dir.path(), &text),
            [
                "[zenoh.lab] `tls` must be a table, found string (expected tls = { dir = \"certs\" }, \
              the folder `segflow certs` wrote)"
            ]
        );
    }

    #[test]
    fn a_certificate_names_the_addresses_peers_reach_its_machine_by() {
        let zenoh = table(
            "[lab]\nlisten = [\"tls/0.0.0.0:7447\", \"tls/lab.local:7448\"]\n\
             [analysis]\nconnect = [\"tls/10.0.0.2:7447\", \"tls/10.0.0.3:9000\"]\n",
        );
        assert_eq!(
            server_names(&zenoh, "lab"),
            ["10.0.0.2", "lab", "lab.local"]
        );
        assert_eq!(server_names(&zenoh, "analysis"), ["analysis"]);
    }
}
