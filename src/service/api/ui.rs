//! The web annotator and viewer (`web/`): static files compiled into the
//! binary, `index.html` at `/` and the rest under `/ui/`.

use super::Path;
use crate::fit::output::{COOL_WARM, STIFFNESS_FLOOR};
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
const FILES: [(&str, &str, &[u8]); 17] = [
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
    web_file!("zip.js", JS),
    web_file!("view-templates.js", JS),
    web_file!("view-annotate.js", JS),
    web_file!("drafts.js", JS),
    web_file!("view-jobs.js", JS),
    web_file!("view-results.js", JS),
    web_file!("view-priors.js", JS),
];

/// The module made here rather than kept in `web/ui/`: the stiffness map's
/// sRGB stops and floor, so that the browser colours as the server does.
const HEAT_STOPS: &str = "heat-stops.js";

fn heat_stops() -> String {
    format!("export const STOPS = {COOL_WARM:?};\nexport const FLOOR = {STIFFNESS_FLOOR:?};\n")
}

const INDEX: &[u8] = include_bytes!("../../../web/index.html");

fn static_file(bytes: &'static [u8], content_type: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type)], bytes).into_response()
}

pub async fn index() -> Response {
    static_file(INDEX, "text/html; charset=utf-8")
}

pub async fn asset(Path(name): Path<String>) -> ApiResult<Response> {
    if name == HEAT_STOPS {
        return Ok(([(header::CONTENT_TYPE, JS)], heat_stops()).into_response());
    }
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
    use super::{heat_stops, COOL_WARM, FILES, STIFFNESS_FLOOR};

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

    #[test]
    fn heat_stops_is_a_module_of_the_servers_colour_map() {
        let module = heat_stops();
        let (stops, floor) = module
            .strip_prefix("export const STOPS = ")
            .and_then(|m| m.strip_suffix(";\n"))
            .and_then(|m| m.split_once(";\nexport const FLOOR = "))
            .unwrap();
        let stops: Vec<[u8; 3]> = serde_json::from_str(stops).unwrap();
        assert_eq!(stops, COOL_WARM);
        assert_eq!(floor.parse::<f64>().unwrap(), STIFFNESS_FLOOR);
    }
}
