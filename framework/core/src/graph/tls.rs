//! Mutual TLS between the graph's machines: the certificate authority and the per-machine
//! certificates that `segflow certs` writes. A plain `tcp/` listener takes any peer on the
//! network; a `tls/` one with these files takes only a peer holding a certificate of the
//! graph's authority.
//!
//! `segflow certs GRAPH --out certs` writes `certs/<machine>/ca.pem`, `cert.pem` and `key.pem`
//! for every machine.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use super::links::{Endpoints, endpoint_parts, reaches};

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

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> toml::Table {
        text.parse().expect("valid TOML")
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
