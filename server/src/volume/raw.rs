//! Raw voxels with a JSON sidecar (`scan.raw` + `scan.raw.json` or `scan.json`).

use serde::{Deserialize, Serialize};

/// The sidecar's fields (also accepted inline in a manifest entry).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSpec {
    pub dims: [u64; 3],
    #[serde(rename = "type")]
    pub voxel_type: String,
    #[serde(default = "default_endian")]
    pub endian: String,
    #[serde(default)]
    pub spacing: Option<[f64; 3]>,
    #[serde(default)]
    pub origin: Option<[f64; 3]>,
}

fn default_endian() -> String {
    "little".into()
}
