//! Requests hyper cannot parse get the API's JSON error object too.
//!
//! Hyper answers such a request itself, before any service sees it, with an
//! empty body and no hook to change it:
//! - 414: a request line whose URI is over 65,534 bytes, the most the
//!   `http` crate's `Uri` holds;
//! - 431: a header section over hyper's read buffer (about 400 KB);
//! - 400: bytes that are not an HTTP/1.1 request.
//!
//! [`JsonParseErrors`] wraps every accepted connection. When hyper writes one
//! of these automatic answers (its head alone: `content-length: 0`, no
//! `content-type`, which no response of the API's own has), the head gets a
//! JSON body naming the problem. Everything else passes through untouched.

use super::error::ApiError;
use axum::http::StatusCode;
use axum::serve::Listener;
use std::io;
use std::pin::Pin;
use std::task::{ready, Context, Poll};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};

/// A listener whose connections answer hyper's parse errors with JSON.
pub struct JsonParseErrors<L>(pub L);

impl<L: Listener> Listener for JsonParseErrors<L>
where
    L::Io: Unpin,
{
    type Io = Connection<L::Io>;
    type Addr = L::Addr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        let (io, addr) = self.0.accept().await;
        (Connection { io, rewrite: None }, addr)
    }

    fn local_addr(&self) -> io::Result<Self::Addr> {
        self.0.local_addr()
    }
}

/// An accepted connection (see the module's documentation).
pub struct Connection<S> {
    io: S,
    rewrite: Option<Rewrite>,
}

/// An automatic answer rewritten and being written out.
struct Rewrite {
    bytes: Vec<u8>,
    written: usize,
    /// The length of hyper's own answer, reported as written once all of
    /// `bytes` is.
    replaces: usize,
}

/// The JSON answer that replaces `head` when `head` is one of hyper's
/// automatic answers to a request it could not parse.
fn json_answer(head: &[u8]) -> Option<Vec<u8>> {
    let (status, code, message) = match head.get(..13)? {
        b"HTTP/1.1 400 " => (
            StatusCode::BAD_REQUEST,
            "malformed",
            "the request is not a valid HTTP/1.1 request",
        ),
        b"HTTP/1.1 414 " => (
            StatusCode::URI_TOO_LONG,
            "uri_too_long",
            "the request's URI is over 65,534 bytes; send long parameters in a body",
        ),
        b"HTTP/1.1 431 " => (
            StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
            "headers_too_large",
            "the request's header section is over the server's limit",
        ),
        _ => return None,
    };
    let head = std::str::from_utf8(head).ok()?.strip_suffix("\r\n\r\n")?;
    let mut lines = head.split("\r\n");
    let status_line = lines.next()?;
    let fields: Vec<&str> = lines.collect();
    let name = |line: &str| {
        line.split_once(':')
            .map(|(n, _)| n.trim().to_ascii_lowercase())
    };
    let empty = fields
        .iter()
        .any(|l| name(l).as_deref() == Some("content-length") && l.ends_with(": 0"));
    let typed = fields
        .iter()
        .any(|l| name(l).as_deref() == Some("content-type"));
    if !empty || typed {
        return None;
    }
    let body = ApiError::new(status, code, message).body_json();
    let mut out = format!(
        "{status_line}\r\ncontent-type: application/json\r\ncontent-length: {}\r\n",
        body.len()
    );
    for line in fields {
        if name(line).as_deref() != Some("content-length") {
            out.push_str(line);
            out.push_str("\r\n");
        }
    }
    out.push_str("\r\n");
    let mut out = out.into_bytes();
    out.extend_from_slice(&body);
    Some(out)
}

impl<S: AsyncWrite + Unpin> Connection<S> {
    /// Writes the rewritten answer out, then reports hyper's as written.
    fn poll_rewrite(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<usize>> {
        let Some(rewrite) = self.rewrite.as_mut() else {
            return Poll::Ready(Ok(0));
        };
        while rewrite.written < rewrite.bytes.len() {
            let n =
                ready!(Pin::new(&mut self.io).poll_write(cx, &rewrite.bytes[rewrite.written..]))?;
            if n == 0 {
                return Poll::Ready(Err(io::ErrorKind::WriteZero.into()));
            }
            rewrite.written += n;
        }
        let replaces = rewrite.replaces;
        self.rewrite = None;
        Poll::Ready(Ok(replaces))
    }
}

impl<S: AsyncRead + Unpin> AsyncRead for Connection<S> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_read(cx, buf)
    }
}

impl<S: AsyncWrite + Unpin> AsyncWrite for Connection<S> {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        let this = self.get_mut();
        if this.rewrite.is_none() {
            match json_answer(buf) {
                Some(bytes) => {
                    this.rewrite = Some(Rewrite {
                        bytes,
                        written: 0,
                        replaces: buf.len(),
                    })
                }
                None => return Pin::new(&mut this.io).poll_write(cx, buf),
            }
        }
        this.poll_rewrite(cx)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        // Hyper queues a response's head as a buffer of its own, first.
        let first = bufs.iter().find(|b| !b.is_empty());
        match first {
            Some(head) if self.rewrite.is_some() || json_answer(head).is_some() => {
                self.poll_write(cx, head)
            }
            _ => Pin::new(&mut self.get_mut().io).poll_write_vectored(cx, bufs),
        }
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hypers_automatic_answers_get_a_json_body() {
        let head = b"HTTP/1.1 414 URI Too Long\r\ncontent-length: 0\r\ndate: Sun, 20 Dec 2026 10:00:00 GMT\r\n\r\n";
        let out = String::from_utf8(json_answer(head).unwrap()).unwrap();
        let (head, body) = out.split_once("\r\n\r\n").unwrap();
        assert!(head.starts_with("HTTP/1.1 414 URI Too Long\r\n"));
        assert!(head.contains("content-type: application/json\r\n"));
        assert!(head.contains(&format!("content-length: {}", body.len())));
        assert!(head.contains("date: Sun, 20 Dec 2026 10:00:00 GMT"));
        assert!(!head.contains("content-length: 0"));
        let json: serde_json::Value = serde_json::from_str(body).unwrap();
        assert_eq!(json["error"]["code"], "uri_too_long");
    }

    #[test]
    fn the_apis_own_responses_pass_through() {
        // An API error: typed, with a body.
        let ours = b"HTTP/1.1 400 Bad Request\r\ncontent-type: application/json\r\ncontent-length: 0\r\n\r\n";
        assert!(json_answer(ours).is_none());
        // Not an error, or an error with a length.
        assert!(json_answer(b"HTTP/1.1 200 OK\r\ncontent-length: 0\r\n\r\n").is_none());
        assert!(json_answer(b"HTTP/1.1 414 URI Too Long\r\ncontent-length: 10\r\n\r\n").is_none());
        // A body chunk, or a head not written whole.
        assert!(json_answer(b"HTTP/1.1 414 URI Too Long\r\ncontent-length: 0\r\n").is_none());
        assert!(json_answer(b"{\"a\": 1}").is_none());
    }
}
