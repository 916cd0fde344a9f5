//! The web annotator and viewer (`web/`): static files compiled into the
//! binary, `index.html` at `/` and the rest under `/ui/`.

use super::Path;
use crate::service::error::{ApiError, ApiResult};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};

/// `(name, Content-Type, bytes)` of a file of `web/ui/`.
macro_rules! web_file {
    ($name:literal, $content_type:expr) => {
        (
            $name,
            $content_type,
            include_bytes!(concat!("../../../web/ui/", $name)),
        )
    };
}

const JS: &str = "text/javascript; charset=utf-8";
const CSS: &str = "text/css; charset=utf-8";

/// Every file of `web/ui/` with its Content-Type.
const FILES: [(&str, &str, &[u8]); 15] = [
    web_file!("style.css", CSS),
    web_file!("main.js", JS),
    web_file!("api.js", JS),
    web_file!("dom.js", JS),
    web_file!("viewer.js", JS),
    web_file!("glb.js", JS),
    web_file!("photo.js", JS),
    web_file!("regions.js", JS),
    web_file!("chart.js", JS),
    web_file!("heat.js", JS),
    web_file!("view-templates.js", JS),
    web_file!("view-annotate.js", JS),
    web_file!("view-jobs.js", JS),
    web_file!("view-results.js", JS),
    web_file!("view-priors.js", JS),
];

const INDEX: &[u8] = include_bytes!("../../../web/index.html");

fn static_file(bytes: &'static [u8], content_type: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type)], bytes).into_response()
}

pub async fn index() -> Response {
    static_file(INDEX, "text/html; charset=utf-8")
}

pub async fn asset(Path(name): Path<String>) -> ApiResult<Response> {
    FILES
        .iter()
        .find(|(file, _, _)| *file == name)
        .map(|&(_, content_type, bytes)| static_file(bytes, content_type))
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::NOT_FOUND,
                "not_found",
                format!("no file /ui/{name}"),
            )
        })
}

#[cfg(test)]
mod tests {
    use super::FILES;

    #[test]
    fn every_file_of_web_ui_is_served() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("web/ui");
        let mut on_disk: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        on_disk.sort();
        let mut served: Vec<String> = FILES.iter().map(|f| f.0.to_string()).collect();
        served.sort();
        assert_eq!(on_disk, served);
    }
}
