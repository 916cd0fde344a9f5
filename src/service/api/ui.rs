//! The web annotator and viewer (`web/`): static files compiled into the
//! binary, `index.html` at `/` and the rest under `/ui/`.

use super::Path;
use crate::service::error::{ApiError, ApiResult};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};

/// Every file of `web/ui/` with its Content-Type.
const FILES: [(&str, &str, &[u8]); 15] = [
    ("style.css", "text/css; charset=utf-8", include_bytes!("../../../web/ui/style.css")),
    ("main.js", JS, include_bytes!("../../../web/ui/main.js")),
    ("api.js", JS, include_bytes!("../../../web/ui/api.js")),
    ("dom.js", JS, include_bytes!("../../../web/ui/dom.js")),
    ("viewer.js", JS, include_bytes!("../../../web/ui/viewer.js")),
    ("glb.js", JS, include_bytes!("../../../web/ui/glb.js")),
    ("photo.js", JS, include_bytes!("../../../web/ui/photo.js")),
    ("regions.js", JS, include_bytes!("../../../web/ui/regions.js")),
    ("chart.js", JS, include_bytes!("../../../web/ui/chart.js")),
    ("heat.js", JS, include_bytes!("../../../web/ui/heat.js")),
    ("view-templates.js", JS, include_bytes!("../../../web/ui/view-templates.js")),
    ("view-annotate.js", JS, include_bytes!("../../../web/ui/view-annotate.js")),
    ("view-jobs.js", JS, include_bytes!("../../../web/ui/view-jobs.js")),
    ("view-results.js", JS, include_bytes!("../../../web/ui/view-results.js")),
    ("view-priors.js", JS, include_bytes!("../../../web/ui/view-priors.js")),
];

const JS: &str = "text/javascript; charset=utf-8";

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
