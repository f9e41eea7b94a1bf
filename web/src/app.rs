//! Browser entry point. The page loads Leaflet's `leaflet.js` first: the `leaflet` crate binds to
//! the global `L`.

use crate::{layout, style};
use leaflet::{LatLng, Map, MapOptions, Polygon, PolylineOptions, TileLayer};
use proto::{CellPriors, MissionFrame, Wgs84};
use wasm_bindgen::prelude::*;

/// Mounts the map into the element with id `element_id`, centred on the mission origin, with the
/// ground server's offline tiles.
#[wasm_bindgen]
pub fn mount(element_id: &str, lat: f64, lon: f64, zoom: f64) -> Result<(), JsValue> {
    let map = Map::new(element_id, &MapOptions::default())?;
    map.set_view(&LatLng::new(lat, lon), zoom);
    TileLayer::new("/tiles/{z}/{x}/{y}.png").add_to(&map);
    // Keep the map alive for the page's lifetime.
    std::mem::forget(map);
    Ok(())
}

/// Draws the grid of `priors_json` (a `CellPriors` as the REST API serves it) onto a new map.
#[wasm_bindgen]
pub fn draw_priors(element_id: &str, lat: f64, lon: f64, priors_json: &str) -> Result<(), JsValue> {
    let priors: CellPriors =
        serde_json::from_str(priors_json).map_err(|e| JsValue::from_str(&format!("bad priors: {e}")))?;
    let frame = MissionFrame::new(Wgs84::new(lat, lon, 0.0));
    let map = Map::new(element_id, &MapOptions::default())?;
    map.set_view(&LatLng::new(lat, lon), 17.0);
    let max = priors.values.iter().copied().fold(0.0f32, f32::max);
    for id in priors.grid.cells() {
        let Some(corners) = layout::cell_corners(&frame, &priors.grid, id) else { continue };
        let rel = if max > 0.0 { priors.get(id).unwrap_or(0.0) / max } else { 0.0 };
        let (colour, opacity) = style::prior_fill(rel);
        let opts = PolylineOptions::default();
        opts.set_color("#222222".to_string());
        opts.set_weight(1.0);
        opts.set_fill(true);
        opts.set_fill_color(colour);
        opts.set_fill_opacity(f64::from(opacity));
        let pts: js_sys::Array = corners.iter().map(|(a, b)| JsValue::from(LatLng::new(*a, *b))).collect();
        Polygon::new_with_options(&pts, &opts).add_to(&map);
    }
    std::mem::forget(map);
    Ok(())
}
