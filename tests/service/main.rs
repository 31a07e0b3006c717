//! The service over HTTP: the real server on an ephemeral port with a temporary
//! database, as the platform, pipelines and dashboards call it. One test binary, one
//! file per theme; `common` holds the harness (`TestApp`).

#[path = "../common/mod.rs"]
mod common;

mod access;
mod audit;
mod cohorts;
mod fhir;
mod jobs;
mod participants;
mod scopes;
mod tracking;
mod uploads;

/// What every theme's tests use.
mod prelude {
    pub(crate) use crate::common::*;
    pub(crate) use hemotwin::fit::Noise;
    pub(crate) use hemotwin::model::{Circulation, Params};
    pub(crate) use hemotwin::store::keys::Role;
    pub(crate) use reqwest::StatusCode;
    pub(crate) use serde_json::{Value, json};
    pub(crate) use std::time::{Duration, Instant};
}

use common::TestApp;
use reqwest::StatusCode;

/// An SVG answer, parsed: its source, texts and the number of lines and circles drawn.
pub(crate) struct Svg {
    pub(crate) source: String,
    pub(crate) texts: Vec<String>,
    pub(crate) paths: usize,
    pub(crate) circles: usize,
}

impl TestApp {
    pub(crate) async fn svg(&self, path: &str) -> Svg {
        let r = self
            .client
            .get(format!("{}{path}", self.base))
            .bearer_auth(&self.admin)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::OK, "{path}");
        assert_eq!(r.headers()["content-type"], "image/svg+xml");
        let source = r.text().await.unwrap();
        let doc = roxmltree::Document::parse(&source)
            .unwrap_or_else(|e| panic!("{path} is not SVG: {e}"));
        assert_eq!(doc.root_element().tag_name().name(), "svg");
        let texts = doc
            .descendants()
            .filter(|n| n.tag_name().name() == "text")
            .map(|n| n.text().unwrap_or("").trim().to_string())
            .collect();
        let paths = doc
            .descendants()
            .filter(|n| n.tag_name().name() == "polyline" || n.tag_name().name() == "path")
            .count();
        let circles = doc
            .descendants()
            .filter(|n| n.tag_name().name() == "circle")
            .count();
        Svg {
            source,
            texts,
            paths,
            circles,
        }
    }
}
