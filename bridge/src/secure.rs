//! The bridge on a shared network: zenoh's own user-password authentication and access
//! control, set up from one directory.
//!
//! ```text
//! DIR/users.txt    the server's: one `user:password` per line (zenoh's dictionary)
//! DIR/client.txt   a client's: its own `user:password`
//! ```
//!
//! A session that cannot authenticate is refused by the server's transport, so it
//! gets nothing. The server's access control (default deny) lets the users of
//! `users.txt` query `<prefix>/<server>/**` and declare their liveliness tokens under
//! `<prefix>/<server>/lease/`, lets replies go back to them, and lets no one
//! subscribe to the others' tokens (their keys are secrets) or declare anything else: a third session cannot declare `<prefix>/<server>/ping` (or any
//! key) through the server to impersonate it. Authentication is a challenge-response
//! (HMAC: no password crosses the link); the traffic itself is not encrypted (TLS is
//! not built into this project's zenoh).

use anyhow::{anyhow, bail, Context as _, Result};
use std::path::{Path, PathBuf};

/// Where a secure setup lives, and what it says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Secure {
    pub dir: PathBuf,
}

fn read_pairs(path: &Path) -> Result<Vec<(String, String)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let Some((u, p)) = line.split_once(':') else {
            bail!("{}:{}: expected user:password", path.display(), i + 1);
        };
        let (u, p) = (u.trim(), p.trim());
        if u.is_empty() || p.is_empty() {
            bail!("{}:{}: empty user or password", path.display(), i + 1);
        }
        if !u
            .bytes()
            .all(|c| c.is_ascii_alphanumeric() || c == b'-' || c == b'_' || c == b'.')
        {
            bail!(
                "{}:{}: user {u:?}: letters, digits, '-', '_', '.' only",
                path.display(),
                i + 1
            );
        }
        out.push((u.to_string(), p.to_string()));
    }
    if out.is_empty() {
        bail!("{}: no user:password line", path.display());
    }
    Ok(out)
}

impl Secure {
    pub fn new(dir: &Path) -> Secure {
        Secure {
            dir: dir.to_path_buf(),
        }
    }

    /// The users the server admits (`users.txt`).
    pub fn users(&self) -> Result<Vec<String>> {
        Ok(read_pairs(&self.dir.join("users.txt"))?
            .into_iter()
            .map(|(u, _)| u)
            .collect())
    }

    /// A client's credentials (`client.txt`, its first line).
    pub fn credentials(&self) -> Result<(String, String)> {
        Ok(read_pairs(&self.dir.join("client.txt"))?.remove(0))
    }

    /// Make a server's configuration secure: authentication against `users.txt`, and
    /// access control over `<prefix>/<server>/**`. `users.txt` is read once, here, and
    /// zenoh is given what it reads (one `user:password` a line, no comment or blank
    /// line) in a private file: keep the returned file until the session is open.
    pub fn apply_server(
        &self,
        c: &mut zenoh::Config,
        prefix: &str,
        server: &str,
    ) -> Result<tempfile::NamedTempFile> {
        let pairs = read_pairs(&self.dir.join("users.txt"))?;
        let users: Vec<String> = pairs.iter().map(|(u, _)| u.clone()).collect();
        let mut dict = tempfile::Builder::new()
            .prefix("armc-users-")
            .tempfile()
            .context("a file for zenoh's user dictionary")?;
        for (u, p) in &pairs {
            use std::io::Write as _;
            writeln!(dict, "{u}:{p}").context("writing zenoh's user dictionary")?;
        }
        dict.as_file().sync_all().ok();
        let set = |c: &mut zenoh::Config, k: &str, v: String| {
            c.insert_json5(k, &v)
                .map_err(|e| anyhow!("zenoh config {k}: {e}"))
        };
        set(
            c,
            "transport/auth/usrpwd/dictionary_file",
            serde_json::to_string(&dict.path().display().to_string())?,
        )?;
        let base = format!("{prefix}/{server}");
        let acl = serde_json::json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": [
                {"id": "ask", "messages": ["query", "liveliness_token"],
                 "flows": ["ingress"], "permission": "allow", "key_exprs": [format!("{base}/**")]},
                {"id": "answer", "messages": ["reply", "liveliness_token", "declare_queryable"], "flows": ["egress"],
                 "permission": "allow", "key_exprs": [format!("{base}/**")]},
                {"id": "confirm", "messages": ["liveliness_query"], "flows": ["egress"],
                 "permission": "allow", "key_exprs": [format!("{base}/lease/*/*")]},
                {"id": "confirmed", "messages": ["reply"], "flows": ["ingress"],
                 "permission": "allow", "key_exprs": [format!("{base}/lease/*/*")]},
            ],
            "subjects": [{"id": "clients", "usernames": users}],
            "policies": [{"rules": ["ask", "answer", "confirm", "confirmed"], "subjects": ["clients"]}],
        });
        set(c, "access_control", acl.to_string())?;
        Ok(dict)
    }

    /// Make a client's configuration present its credentials.
    pub fn apply_client(&self, c: &mut zenoh::Config) -> Result<()> {
        let (user, password) = self.credentials()?;
        c.insert_json5("transport/auth/usrpwd/user", &serde_json::to_string(&user)?)
            .map_err(|e| anyhow!("zenoh config user: {e}"))?;
        c.insert_json5(
            "transport/auth/usrpwd/password",
            &serde_json::to_string(&password)?,
        )
        .map_err(|e| anyhow!("zenoh config password: {e}"))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_users_and_refuses_bad_lines() {
        let dir = std::env::temp_dir().join(format!("armc-secure-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("users.txt"), "# lab\nalice:s3cret\nbob:pw\n").unwrap();
        std::fs::write(dir.join("client.txt"), "alice:s3cret\n").unwrap();
        let s = Secure::new(&dir);
        assert_eq!(s.users().unwrap(), ["alice", "bob"]);
        assert_eq!(s.credentials().unwrap(), ("alice".into(), "s3cret".into()));
        let mut c = zenoh::Config::default();
        s.apply_server(&mut c, "armc", "lab").unwrap();
        s.apply_client(&mut c).unwrap();
        std::fs::write(dir.join("users.txt"), "nopassword\n").unwrap();
        let e = s.users().unwrap_err().to_string();
        assert!(e.contains("users.txt:1"), "{e}");
        std::fs::write(dir.join("users.txt"), "a b:c\n").unwrap();
        assert!(s.users().is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
