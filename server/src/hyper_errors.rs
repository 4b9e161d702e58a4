//! The JSON error body for the answers hyper writes itself. A request whose head hyper cannot
//! parse (a malformed request line: 400; a URI over 65 534 bytes: 414; a head over
//! [`crate::connections::MAX_HEADER_BYTES`] or with more than
//! [`crate::connections::MAX_HEADERS`] fields: 431) never reaches the router: hyper answers it
//! with an empty body and closes. hyper has no hook for that answer, so this wraps the
//! connection's IO and, when the bytes hyper writes are exactly such an answer (one of those
//! statuses with `content-length: 0`; every answer of the router carries a JSON body), writes
//! the same head with `{"error": "…"}` instead. Nothing else is touched (vectored writes of a
//! head and a body pass straight through).

use hyper::rt::{Read, ReadBufCursor, Write};
use std::io;
use std::pin::Pin;
use std::task::{ready, Context, Poll};

/// The statuses hyper writes itself, with the message each gets.
const HYPER_ANSWERS: [(&[u8], &str); 3] = [
    (b"HTTP/1.1 400 ", "the request line or a header could not be parsed"),
    (b"HTTP/1.1 414 ", "the request URI is over 65534 bytes; the limit is 8 KiB (docs/server.md, \"Limits and errors\")"),
    (
        b"HTTP/1.1 431 ",
        "the request head is over 64 KiB or has more than 100 header fields (docs/server.md, \"Limits and errors\")",
    ),
];
const EMPTY_LENGTH: &[u8] = b"\r\ncontent-length: 0\r\n";

/// A connection's IO whose hyper-made error answers get the JSON body.
pub struct JsonErrorIo<T> {
    inner: T,
    /// A rewritten answer still to be written, and how much of it was.
    pending: Option<(Vec<u8>, usize)>,
}

impl<T> JsonErrorIo<T> {
    pub fn new(inner: T) -> Self {
        Self { inner, pending: None }
    }
}

/// `buf` with a JSON body, when it is one of hyper's bodiless error answers.
fn rewrite(buf: &[u8]) -> Option<Vec<u8>> {
    let (_, message) = HYPER_ANSWERS.iter().find(|(prefix, _)| buf.starts_with(prefix))?;
    let head_end = buf.windows(4).position(|w| w == b"\r\n\r\n")?;
    if head_end + 4 != buf.len() {
        return None;
    }
    let head = &buf[..head_end + 2];
    let at = head.windows(EMPTY_LENGTH.len()).position(|w| w.eq_ignore_ascii_case(EMPTY_LENGTH))?;
    let body = serde_json::json!({ "error": message }).to_string();
    let mut out = Vec::with_capacity(buf.len() + body.len() + 64);
    out.extend_from_slice(&head[..at + 2]);
    out.extend_from_slice(b"content-type: application/json\r\n");
    out.extend_from_slice(format!("content-length: {}\r\n", body.len()).as_bytes());
    out.extend_from_slice(&head[at + EMPTY_LENGTH.len()..]);
    out.extend_from_slice(b"\r\n");
    out.extend_from_slice(body.as_bytes());
    Some(out)
}

impl<T: Write + Unpin> JsonErrorIo<T> {
    /// Writes what is pending; ready once nothing is.
    fn poll_pending(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        while let Some((bytes, done)) = &mut self.pending {
            if *done == bytes.len() {
                self.pending = None;
                break;
            }
            let n = ready!(Pin::new(&mut self.inner).poll_write(cx, &bytes[*done..]))?;
            if n == 0 {
                return Poll::Ready(Err(io::ErrorKind::WriteZero.into()));
            }
            *done += n;
        }
        Poll::Ready(Ok(()))
    }
}

impl<T: Read + Unpin> Read for JsonErrorIo<T> {
    fn poll_read(self: Pin<&mut Self>, cx: &mut Context<'_>, buf: ReadBufCursor<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_read(cx, buf)
    }
}

impl<T: Write + Unpin> Write for JsonErrorIo<T> {
    fn poll_write(self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        let this = self.get_mut();
        ready!(this.poll_pending(cx))?;
        if let Some(out) = rewrite(buf) {
            this.pending = Some((out, 0));
            // What hyper gave is taken whole; the rewritten bytes go out before anything else.
            let _ = this.poll_pending(cx)?;
            return Poll::Ready(Ok(buf.len()));
        }
        Pin::new(&mut this.inner).poll_write(cx, buf)
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        ready!(this.poll_pending(cx))?;
        Pin::new(&mut this.inner).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        ready!(this.poll_pending(cx))?;
        Pin::new(&mut this.inner).poll_shutdown(cx)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }

    /// hyper hands a bodiless answer over as its head alone, so a write of one buffer is
    /// checked as [`Self::poll_write`] does; anything else goes straight through (an answer
    /// with a body is never hyper's own).
    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let mut nonempty = bufs.iter().filter(|b| !b.is_empty());
        if let (Some(only), None) = (nonempty.next(), nonempty.next()) {
            return self.poll_write(cx, only);
        }
        let this = self.get_mut();
        ready!(this.poll_pending(cx))?;
        Pin::new(&mut this.inner).poll_write_vectored(cx, bufs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_hypers_bodiless_error_answers_are_rewritten() {
        let hyper = b"HTTP/1.1 431 Request Header Fields Too Large\r\nconnection: close\r\ncontent-length: 0\r\ndate: x\r\n\r\n";
        let out = String::from_utf8(rewrite(hyper).unwrap()).unwrap();
        let (head, body) = out.split_once("\r\n\r\n").unwrap();
        assert!(head.contains("content-type: application/json"), "{head}");
        assert!(head.contains(&format!("content-length: {}", body.len())), "{head}");
        assert!(head.contains("connection: close") && head.contains("date: x"), "{head}");
        let v: serde_json::Value = serde_json::from_str(body).unwrap();
        assert!(v["error"].as_str().unwrap().contains("64 KiB"));
        let ours = b"HTTP/1.1 414 URI Too Long\r\ncontent-type: application/json\r\ncontent-length: 12\r\n\r\n{\"error\":\"\"}";
        assert!(rewrite(ours).is_none());
        assert!(rewrite(b"HTTP/1.1 200 OK\r\ncontent-length: 0\r\n\r\n").is_none());
    }
}
