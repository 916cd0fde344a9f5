//! Bearer tokens from `--token-file`: one `read TOKEN` or `write TOKEN` per
//! line (`#` comments and blank lines ignored). A read token may GET; every
//! other method needs a write token.

use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Access {
    Read,
    Write,
}

#[derive(Debug, Clone, Default)]
pub struct Tokens {
    tokens: Vec<(String, Access)>,
}

/// A token file that cannot be used, by line (from 1).
#[derive(Debug, thiserror::Error)]
pub enum TokenFileError {
    #[error("line {0}: expected `read TOKEN` or `write TOKEN`")]
    Shape(usize),
    #[error("line {0}: unknown access {1:?} (expected read or write)")]
    Access(usize, String),
    #[error("line {0}: a token needs at least 16 characters")]
    Short(usize),
    #[error("no tokens")]
    Empty,
    #[error("{path}")]
    Read {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{path}")]
    In {
        path: std::path::PathBuf,
        source: Box<TokenFileError>,
    },
}

impl Tokens {
    /// Tokens from a token file's text: `read TOKEN` or `write TOKEN` per
    /// line, `#` comments and blank lines skipped.
    pub fn parse(text: &str) -> Result<Tokens, TokenFileError> {
        let mut tokens = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let mut words = line.split_whitespace();
            let (Some(kind), Some(token), None) = (words.next(), words.next(), words.next()) else {
                return Err(TokenFileError::Shape(n + 1));
            };
            let access = match kind {
                "read" => Access::Read,
                "write" => Access::Write,
                other => return Err(TokenFileError::Access(n + 1, other.to_string())),
            };
            if token.len() < 16 {
                return Err(TokenFileError::Short(n + 1));
            }
            tokens.push((token.to_string(), access));
        }
        if tokens.is_empty() {
            return Err(TokenFileError::Empty);
        }
        Ok(Tokens { tokens })
    }

    pub fn load(path: &Path) -> Result<Tokens, TokenFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| TokenFileError::Read {
            path: path.to_owned(),
            source,
        })?;
        Tokens::parse(&text).map_err(|e| TokenFileError::In {
            path: path.to_owned(),
            source: Box::new(e),
        })
    }

    /// The access a presented token grants, compared in constant time per token.
    pub fn access(&self, presented: &str) -> Option<Access> {
        let mut found = None;
        for (token, access) in &self.tokens {
            let same = token.len() == presented.len()
                && token
                    .bytes()
                    .zip(presented.bytes())
                    .fold(0u8, |acc, (a, b)| acc | (a ^ b))
                    == 0;
            if same {
                found = found.max(Some(*access));
            }
        }
        found
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_grants() {
        let t = Tokens::parse("# lab\nread rrrrrrrrrrrrrrrr\nwrite wwwwwwwwwwwwwwww\n").unwrap();
        assert_eq!(t.access("rrrrrrrrrrrrrrrr"), Some(Access::Read));
        assert_eq!(t.access("wwwwwwwwwwwwwwww"), Some(Access::Write));
        assert_eq!(t.access("nope"), None);
        assert!(Tokens::parse("admin xxxxxxxxxxxxxxxx").is_err());
        assert!(Tokens::parse("read short").is_err());
        assert!(Tokens::parse("").is_err());
    }
}
