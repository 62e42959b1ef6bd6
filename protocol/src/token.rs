//! The run token: the secret a host presents to join a run on another machine (the
//! `gateway` crate passes it to Zenoh's user/password authentication). 128 random bits as
//! hex, kept in an owner-only file in the run directory and shown in the terminal, never
//! written to a log.

use std::path::Path;

/// A token error, one line naming the file.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct TokenError(pub String);

/// A new run token: 128 random bits from the kernel, as hex.
pub fn new_token() -> Result<String, TokenError> {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .map_err(|e| TokenError(format!("/dev/urandom: {e}")))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Writes `text` to `path` readable by its owner only (the token and the password
/// dictionary are secrets).
pub fn write_private(path: &Path, text: &str) -> Result<(), TokenError> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(true)
        .write(true)
        .mode(0o600)
        .open(path)
        .map_err(|e| TokenError(format!("{}: {e}", path.display())))?;
    file.write_all(text.as_bytes())
        .map_err(|e| TokenError(format!("{}: {e}", path.display())))?;
    Ok(())
}

/// The token in `path` (its first line).
pub fn read_token(path: &Path) -> Result<String, TokenError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| TokenError(format!("token file {}: {e}", path.display())))?;
    let token = text.lines().next().unwrap_or("").trim().to_string();
    if token.is_empty() || token.contains(':') {
        return Err(TokenError(format!(
            "token file {}: expected the run's token on its first line",
            path.display()
        )));
    }
    Ok(token)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_token_is_random_private_and_read_back_and_a_bad_file_is_named() {
        let dir = std::env::temp_dir().join(format!("cops-token-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("token");
        let token = new_token().unwrap();
        assert_eq!(token.len(), 32);
        write_private(&file, &format!("{token}\n")).unwrap();
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&file).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        assert_eq!(read_token(&file).unwrap(), token);
        write_private(&file, "\n").unwrap();
        assert!(
            read_token(&file)
                .unwrap_err()
                .to_string()
                .contains("first line")
        );
        assert!(
            read_token(&dir.join("missing"))
                .unwrap_err()
                .to_string()
                .starts_with("token file")
        );
        std::fs::remove_dir_all(&dir).unwrap();
        assert_ne!(new_token().unwrap(), new_token().unwrap());
    }
}
