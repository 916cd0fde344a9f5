//! A minimal HTTP/1 client of the API (hyper), for `fauna bench serve` and
//! the integration tests: requests with a bearer token, and a reader of
//! Server-Sent Events.

use axum::body::Bytes;
use axum::http::{HeaderMap, Method, Request};
use http_body_util::{BodyExt, Full};
use hyper::body::Incoming;
use hyper_util::client::legacy::connect::HttpConnector;
use hyper_util::rt::TokioExecutor;

#[derive(Clone)]
pub struct Client {
    http: hyper_util::client::legacy::Client<HttpConnector, Full<Bytes>>,
    base: String,
    token: Option<String>,
}

/// A whole response.
#[derive(Debug, Clone)]
pub struct Reply {
    pub status: u16,
    pub headers: HeaderMap,
    pub body: Vec<u8>,
}

impl Reply {
    /// The body as JSON (`Null` when it is not JSON).
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or(serde_json::Value::Null)
    }

    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.get(name).and_then(|v| v.to_str().ok())
    }
}

pub type Error = Box<dyn std::error::Error + Send + Sync>;

/// Whether the connection closed before any answer came.
fn closed_unanswered(e: &hyper_util::client::legacy::Error) -> bool {
    std::error::Error::source(e)
        .and_then(|s| s.downcast_ref::<hyper::Error>())
        .is_some_and(hyper::Error::is_incomplete_message)
}

impl Client {
    /// A client of the server at `base`, e.g. `http://127.0.0.1:8080`.
    pub fn new(base: &str) -> Client {
        let mut connector = HttpConnector::new();
        connector.set_nodelay(true);
        Client {
            http: hyper_util::client::legacy::Client::builder(TokioExecutor::new())
                .pool_max_idle_per_host(256)
                .build(connector),
            base: base.trim_end_matches('/').to_string(),
            token: None,
        }
    }

    /// The same server and token on a new connection pool.
    pub fn fresh(&self) -> Client {
        Client {
            token: self.token.clone(),
            ..Client::new(&self.base)
        }
    }

    pub fn with_token(&self, token: Option<&str>) -> Client {
        Client {
            token: token.map(str::to_string),
            ..self.clone()
        }
    }

    fn request(
        &self,
        method: Method,
        path: &str,
        headers: &[(&str, &str)],
        body: Vec<u8>,
    ) -> Result<Request<Full<Bytes>>, Error> {
        let mut builder = Request::builder()
            .method(method)
            .uri(format!("{}{path}", self.base));
        if let Some(token) = &self.token {
            builder = builder.header("authorization", format!("Bearer {token}"));
        }
        for (name, value) in headers {
            builder = builder.header(*name, *value);
        }
        Ok(builder.body(Full::new(Bytes::from(body)))?)
    }

    /// Sends a request and reads the whole reply. A GET whose pooled
    /// connection the server closed as it was sent (after answering a
    /// request without reading its body, say) is sent once more on a new
    /// one, as HTTP lets a client do with a request that changes nothing.
    pub async fn send(
        &self,
        method: Method,
        path: &str,
        headers: &[(&str, &str)],
        body: Vec<u8>,
    ) -> Result<Reply, Error> {
        let once = self
            .http
            .request(self.request(method.clone(), path, headers, body.clone())?)
            .await;
        let response = match once {
            Err(e) if method == Method::GET && closed_unanswered(&e) => {
                self.http
                    .request(self.request(method, path, headers, body)?)
                    .await?
            }
            other => other?,
        };
        let status = response.status().as_u16();
        let headers = response.headers().clone();
        let body = response.into_body().collect().await?.to_bytes().to_vec();
        Ok(Reply {
            status,
            headers,
            body,
        })
    }

    pub async fn get(&self, path: &str) -> Result<Reply, Error> {
        self.send(Method::GET, path, &[], Vec::new()).await
    }

    pub async fn delete(&self, path: &str) -> Result<Reply, Error> {
        self.send(Method::DELETE, path, &[], Vec::new()).await
    }

    pub async fn post_json(&self, path: &str, body: &serde_json::Value) -> Result<Reply, Error> {
        self.send(
            Method::POST,
            path,
            &[("content-type", "application/json")],
            body.to_string().into_bytes(),
        )
        .await
    }

    /// Opens an event stream (`headers` e.g. `Last-Event-ID`).
    pub async fn events(
        &self,
        path: &str,
        headers: &[(&str, &str)],
    ) -> Result<(u16, HeaderMap, EventReader), Error> {
        let response = self
            .http
            .request(self.request(Method::GET, path, headers, Vec::new())?)
            .await?;
        let status = response.status().as_u16();
        let headers = response.headers().clone();
        Ok((
            status,
            headers,
            EventReader {
                body: response.into_body(),
                buffer: String::new(),
            },
        ))
    }
}

/// One Server-Sent Event.
#[derive(Debug, Clone, PartialEq)]
pub struct SseEvent {
    pub id: Option<String>,
    pub event: Option<String>,
    pub data: String,
}

/// Reads the events of a `text/event-stream` body (comments, the keep-alives, skipped).
pub struct EventReader {
    body: Incoming,
    buffer: String,
}

impl EventReader {
    /// The next event, or `None` when the stream ended.
    pub async fn next(&mut self) -> Result<Option<SseEvent>, Error> {
        loop {
            if let Some(end) = self.buffer.find("\n\n") {
                let block: String = self.buffer.drain(..end + 2).collect();
                let mut event = SseEvent {
                    id: None,
                    event: None,
                    data: String::new(),
                };
                let mut any = false;
                for line in block.lines() {
                    let (field, value) = line.split_once(':').unwrap_or((line, ""));
                    let value = value.strip_prefix(' ').unwrap_or(value);
                    match field {
                        "id" => event.id = Some(value.into()),
                        "event" => event.event = Some(value.into()),
                        "data" => {
                            if any {
                                event.data.push('\n');
                            }
                            event.data.push_str(value);
                            any = true;
                        }
                        _ => {}
                    }
                }
                if any || event.id.is_some() {
                    return Ok(Some(event));
                }
                continue;
            }
            match self.body.frame().await {
                None => return Ok(None),
                Some(frame) => {
                    if let Ok(data) = frame?.into_data() {
                        self.buffer.push_str(&String::from_utf8_lossy(&data));
                    }
                }
            }
        }
    }
}
