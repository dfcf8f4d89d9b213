//! `segflow certs GRAPH --out DIR`: a certificate authority of the graph's own and one
//! certificate per machine, for the `tls = { dir = "DIR" }` shorthand of `[zenoh.<machine>]`.
//! With them, a machine's `tls/` links take only peers holding a certificate of this
//! authority, that is the graph's own machines.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::{Args, FromArgMatches};
use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DistinguishedName, DnType,
    ExtendedKeyUsagePurpose, IsCa, KeyPair, KeyUsagePurpose,
};
use segflow::Registry;
use segflow::graph::{self, Links, tls::TlsFiles};
use segflow_runtime::cli::{CliError, Tool};

/// Create a certificate authority and one certificate per machine of a graph, for mutual TLS
/// between its machines.
///
/// With `tls = { dir = "DIR" }` and `tls/` endpoints in each `[zenoh.<machine>]` table, a
/// machine's links take only peers holding a certificate of this authority.
///
/// Writes DIR/<machine>/ca.pem (the authority), cert.pem and key.pem (readable by its owner
/// only) for every machine; copy each machine's folder to that machine, at the same path. A
/// certificate names its machine and the addresses the graph's endpoints reach it by (peers
/// check them when they connect): run again after changing them. The authority's key is not
/// kept, so no certificate can be added later: to add a machine, run again with --force and
/// copy every folder anew.
#[derive(Debug, Args)]
struct CertsArgs {
    /// The graph file (TOML); every machine that runs one of its nodes gets a certificate.
    graph: PathBuf,
    /// The folder to write: DIR/<machine>/ca.pem, cert.pem and key.pem for each machine.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Replace certificate files already there (every machine then needs its folder anew).
    #[arg(long)]
    force: bool,
}

/// `segflow certs GRAPH --out DIR`.
pub fn certs() -> Tool {
    let command = CertsArgs::augment_args(clap::Command::new("certs"));
    Tool {
        command,
        run: run_certs,
    }
}

fn run_certs(matches: &clap::ArgMatches, registry: &Registry) -> Result<(), CliError> {
    let args = CertsArgs::from_arg_matches(matches).map_err(|e| CliError::Usage(e.to_string()))?;
    // The links are not verified: they would look for the certificates this command writes.
    let checked =
        graph::load_file(&args.graph, &[], registry, Links::Trust).map_err(CliError::Graph)?;
    let machines = graph::plan::plan(&checked);
    let machines: Vec<&str> = machines.machine_names();
    let written = write_certs(
        &checked.name,
        &checked.zenoh,
        &machines,
        &args.out,
        args.force,
    )?;
    for (machine, names) in written {
        println!(
            "{}: certificate for {}",
            args.out.join(machine).display(),
            names.join(", ")
        );
    }
    println!(
        "copy each machine's folder to that machine (the key.pem files are secret); \
         `tls = {{ dir = \"{}\" }}` in its [zenoh.<machine>] table reads it",
        args.out.display()
    );
    Ok(())
}

/// Writes the authority and every machine's certificate and key under `out`; returns each
/// machine with the names its certificate carries. Refuses, before writing anything, when a
/// file is already there and `force` is false.
fn write_certs<'m>(
    graph: &str,
    zenoh: &toml::Table,
    machines: &[&'m str],
    out: &Path,
    force: bool,
) -> anyhow::Result<Vec<(&'m str, Vec<String>)>> {
    let files: Vec<TlsFiles> = machines.iter().map(|m| TlsFiles::in_dir(out, m)).collect();
    if !force {
        let existing: Vec<String> = files
            .iter()
            .flat_map(|f| f.each())
            .filter(|(_, p)| p.exists())
            .map(|(_, p)| p.display().to_string())
            .collect();
        if !existing.is_empty() {
            anyhow::bail!(
                "{} already exist{}; pass --force to replace them (every machine then needs its folder anew)",
                existing.join(", "),
                if existing.len() == 1 { "s" } else { "" }
            );
        }
    }
    let mut ca = CertificateParams::default();
    ca.distinguished_name = name(&format!("segflow graph `{graph}` authority"));
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca = CertifiedIssuer::self_signed(ca, KeyPair::generate()?)?;
    let mut written = Vec::new();
    for (machine, files) in machines.iter().zip(&files) {
        let names = graph::tls::server_names(zenoh, machine);
        let mut params = CertificateParams::new(names.clone())
            .with_context(|| format!("machine `{machine}`: a name its certificate cannot carry"))?;
        params.distinguished_name = name(machine);
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        // Each end of a link is both: the listener shows its certificate as a server, the
        // machine that connects as a client.
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        params.use_authority_key_identifier_extension = true;
        let key = KeyPair::generate()?;
        let cert = params.signed_by(&key, &ca)?;
        std::fs::create_dir_all(files.folder())
            .with_context(|| format!("cannot make the folder {}", files.folder().display()))?;
        write_file(&files.ca, &ca.pem(), 0o644)?;
        write_file(&files.cert, &cert.pem(), 0o644)?;
        write_file(&files.key, &key.serialize_pem(), 0o600)?;
        written.push((*machine, names));
    }
    Ok(written)
}

fn name(common: &str) -> DistinguishedName {
    let mut name = DistinguishedName::new();
    name.push(DnType::CommonName, common);
    name
}

/// Writes `text` to `path` with permissions `mode` (on Unix), also when the file was there
/// with other permissions.
fn write_file(path: &Path, text: &str, mode: u32) -> anyhow::Result<()> {
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::{OpenOptionsExt as _, PermissionsExt as _};
        options.mode(mode);
        // A file replaced with --force keeps its permissions on open: narrow them first.
        if path.exists() {
            std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
                .with_context(|| format!("cannot set the permissions of {}", path.display()))?;
        }
    }
    #[cfg(not(unix))]
    let _ = mode;
    options
        .open(path)
        .and_then(|mut f| f.write_all(text.as_bytes()))
        .with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_private_and_nothing_is_replaced_without_force() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("certs");
        let zenoh: toml::Table = "[lab]\nlisten = [\"tls/0.0.0.0:7447\"]\n\
                                  [analysis]\nconnect = [\"tls/127.0.0.1:7447\"]\n"
            .parse()
            .unwrap();
        let written = write_certs("g", &zenoh, &["lab", "analysis"], &out, false).unwrap();
        assert_eq!(
            written,
            [
                ("lab", vec!["127.0.0.1".to_owned(), "lab".to_owned()]),
                ("analysis", vec!["analysis".to_owned()])
            ]
        );
        let lab = TlsFiles::in_dir(&out, "lab");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt as _;
            let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode(&lab.key), 0o600);
            assert_eq!(mode(&lab.cert), 0o644);
        }
        let ca = std::fs::read_to_string(&lab.ca).unwrap();
        assert!(ca.starts_with("-----BEGIN CERTIFICATE-----"));
        assert_eq!(
            ca,
            std::fs::read_to_string(TlsFiles::in_dir(&out, "analysis").ca).unwrap(),
            "one authority for every machine"
        );
        let error = write_certs("g", &zenoh, &["lab", "analysis"], &out, false)
            .expect_err("files are there")
            .to_string();
        assert!(
            error.starts_with(&format!("{}, ", lab.ca.display())),
            "{error}"
        );
        assert!(
            error.ends_with(
                "pass --force to replace them (every machine then needs its folder anew)"
            ),
            "{error}"
        );
        assert_eq!(
            std::fs::read_to_string(&lab.ca).unwrap(),
            ca,
            "left unchanged"
        );
        write_certs("g", &zenoh, &["lab", "analysis"], &out, true).unwrap();
        assert_ne!(
            std::fs::read_to_string(&lab.ca).unwrap(),
            ca,
            "a new authority"
        );
    }
}
