//! Certificates made at run time with the `openssl` command line, for the mutual-TLS tests:
//! an authority (CA) and certificates it signs, one per identity, the common name being the
//! identity (a vehicle id, `ground`, `router`). Keys live in the test's temporary directory
//! and die with it; none is ever committed.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// An authority and the directory its files live in.
pub struct Authority {
    dir: PathBuf,
    /// The CA certificate (PEM): what every member trusts.
    pub ca: PathBuf,
    ca_key: PathBuf,
}

/// A certificate and its private key (PEM).
#[derive(Clone, Debug)]
pub struct Identity {
    /// The common name.
    pub name: String,
    /// The certificate, signed by its authority.
    pub certificate: PathBuf,
    /// Its private key (PKCS#8).
    pub key: PathBuf,
}

fn openssl(args: &[&str], dir: &Path) {
    let mut c = Command::new("openssl");
    c.args(args).current_dir(dir);
    let out = crate::run(c, Duration::from_secs(30));
    assert!(
        out.status.success(),
        "openssl {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

impl Authority {
    /// A new self-signed authority named `name` in `dir` (created).
    pub fn new(dir: &Path, name: &str) -> Self {
        std::fs::create_dir_all(dir).expect("pki dir");
        let ca = dir.join("ca.pem");
        let ca_key = dir.join("ca.key");
        openssl(
            &[
                "req",
                "-x509",
                "-newkey",
                "ec",
                "-pkeyopt",
                "ec_paramgen_curve:prime256v1",
                "-nodes",
                "-keyout",
                "ca.key",
                "-out",
                "ca.pem",
                "-days",
                "2",
                "-subj",
                &format!("/CN={name}"),
                "-addext",
                "basicConstraints=critical,CA:TRUE",
                "-addext",
                "keyUsage=critical,keyCertSign,cRLSign",
            ],
            dir,
        );
        Self {
            dir: dir.to_path_buf(),
            ca,
            ca_key,
        }
    }

    /// A certificate for `name` (the common name), valid for loopback (`127.0.0.1`,
    /// `localhost`) as a server and as a client.
    pub fn issue(&self, name: &str) -> Identity {
        let key = self.dir.join(format!("{name}.key"));
        let csr = self.dir.join(format!("{name}.csr"));
        let certificate = self.dir.join(format!("{name}.pem"));
        let ext = self.dir.join(format!("{name}.ext"));
        std::fs::write(
            &ext,
            "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\n\
             extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=IP:127.0.0.1,DNS:localhost\n",
        )
        .expect("extensions file");
        let s = |p: &Path| p.display().to_string();
        openssl(
            &[
                "req",
                "-newkey",
                "ec",
                "-pkeyopt",
                "ec_paramgen_curve:prime256v1",
                "-nodes",
                "-keyout",
                &s(&key),
                "-out",
                &s(&csr),
                "-subj",
                &format!("/CN={name}"),
            ],
            &self.dir,
        );
        let serial = format!(
            "{}",
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(1, |d| d.as_nanos())
        );
        openssl(
            &[
                "x509",
                "-req",
                "-in",
                &s(&csr),
                "-CA",
                &s(&self.ca),
                "-CAkey",
                &s(&self.ca_key),
                "-set_serial",
                &serial,
                "-days",
                "2",
                "-extfile",
                &s(&ext),
                "-out",
                &s(&certificate),
            ],
            &self.dir,
        );
        Identity {
            name: name.to_string(),
            certificate,
            key,
        }
    }
}

impl Identity {
    /// The `[zenoh.tls]` table of a boresight config for this identity: mutual TLS, the
    /// same certificate for listening and connecting, `ca` trusted.
    pub fn tls_toml(&self, ca: &Path) -> String {
        let q = |p: &Path| format!("{:?}", p.display().to_string());
        format!(
            "[zenoh.tls]\nroot_ca_certificate = {}\nlisten_certificate = {}\nlisten_private_key = {}\n\
             connect_certificate = {}\nconnect_private_key = {}\nenable_mtls = true\n",
            q(ca),
            q(&self.certificate),
            q(&self.key),
            q(&self.certificate),
            q(&self.key),
        )
    }
}
