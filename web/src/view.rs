//! The panels as HTML, pure functions of the API's JSON (tested on the host). Every value from
//! the server goes through [`esc`]; buttons carry `data-action` for the page's one click
//! handler. Touch targets are at least 48 px (the stylesheet), nothing needs hover.

use serde_json::Value;
use std::fmt::Write;

/// Escapes text for HTML content and attribute values.
pub fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

/// "12 s", "4 min", "2 h".
pub fn ago(s: f64) -> String {
    if !s.is_finite() || s < 0.0 {
        return "?".into();
    }
    if s < 90.0 {
        format!("{s:.0} s")
    } else if s < 5400.0 {
        format!("{:.0} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

/// Mission time as "h:mm:ss" or "m:ss".
pub fn clock(s: f64) -> String {
    if !s.is_finite() || s < 0.0 {
        return "?".into();
    }
    let t = s.round() as u64;
    let (h, m, sec) = (t / 3600, t / 60 % 60, t % 60);
    if h > 0 { format!("{h}:{m:02}:{sec:02}") } else { format!("{m}:{sec:02}") }
}

/// The detections the bar counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Tally {
    pub detections: usize,
    pub confirmed: usize,
    /// Those where a field team found the person.
    pub found: usize,
}

/// What a live detection event should tell a phone at once, in words for a toast: a person
/// newly confirmed by the drone's double check. Nothing for a candidate, a rejection, or news
/// about one already confirmed (a field check, a re-sent state).
pub fn confirmed_news(before: Option<&str>, d: &Value) -> Option<String> {
    if d["state"] != "confirmed" || before == Some("confirmed") {
        return None;
    }
    Some(format!(
        "person confirmed: detection {}-{} ({:.0} %), the red marker",
        d["drone"].as_u64()?,
        d["detection"].as_u64()?,
        d["confidence"].as_f64().unwrap_or(0.0) * 100.0
    ))
}

/// What the drone last said it was doing, and how its last search ended, if it said so.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Doing<'a> {
    /// The flight mode of its last status (`proto::wire::FlightMode` as the API writes it).
    pub mode: Option<&'a str>,
    /// The end's reason in words, and whether it was a fault.
    pub ended: Option<(&'a str, bool)>,
}

/// Modes after a search: the bar says why it ended beside them. In the others a new search is
/// under way, and the end is an older flight's.
const AFTER_SEARCH: [&str; 3] = ["idle", "return_home", "landed"];

/// The status bar: link, battery, uplink queue, detections.
pub fn bar(
    online: bool,
    contact_s: Option<f64>,
    doing: Doing,
    battery: Option<u64>,
    uplink: u64,
    tally: Tally,
    unknown: &[u16],
) -> String {
    let Tally { detections: dets, confirmed, found } = tally;
    let found = if found > 0 { format!(r#", <b class="ok">{found} found</b>"#) } else { String::new() };
    let contact = match contact_s {
        Some(s) => format!("drone {} ago", ago(s)),
        None => "no contact yet".into(),
    };
    let stale = contact_s.is_none_or(|s| s > 120.0);
    // What the drone last said it was doing; a pilot in control is flagged like a stale contact.
    let doing = doing.mode.map_or(String::new(), |m| {
        let (text, class) = flight_mode(m);
        match doing.ended {
            // A fault is flagged: a silent camera or a lost autopilot needs the team's eyes.
            Some((why, fault)) if AFTER_SEARCH.contains(&m) => {
                format!(r#"<span class="{}">{text}: {}</span>"#, if fault { "bad" } else { class }, esc(why))
            }
            _ => format!(r#"<span class="{class}">{text}</span>"#),
        }
    });
    format!(
        r#"<span class="{}">{}</span><span class="{}">{contact}</span>{doing}<span>battery {}</span><span>uplink {uplink} queued</span><span>{dets} detections, {confirmed} confirmed{found}</span>"#,
        if online { "ok" } else { "bad" },
        if online { "live" } else { "offline" },
        if stale { "bad" } else { "ok" },
        battery.map_or("?".to_string(), |b| format!("{b} %")),
    ) + &unknown
        .iter()
        .map(|d| format!(r#"<span class="bad">drone {d} sends but is in no mission</span>"#))
        .collect::<String>()
}

/// A status's flight mode (`proto::wire::FlightMode`, as the API writes it) in words, and the
/// bar's class for it.
fn flight_mode(mode: &str) -> (String, &'static str) {
    let text = match mode {
        "idle" => "search over",
        "transit" => "flying to a cell",
        "scanning" => "scanning",
        "resampling" => "re-sampling a detection",
        "paused" => "paused by the operator",
        "return_home" => "flying home",
        "landed" => "landed",
        "taking_off" => "taking off",
        "manual" => "pilot in control",
        other => return (esc(other), ""),
    };
    (text.to_string(), if mode == "manual" { "bad" } else { "" })
}

/// The operator's tools (brush, send, commands, share, import) or the team's legend only.
pub fn tools(mission: i64, role: &str, brush: f32, size: u32, dirty: bool, revision: u64, uplink: &str) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        r#"<div class="legend"><span class="sw p0"></span>unlikely <span class="sw p1"></span>likely <span class="sw scanned"></span>scanned <span class="sw next"></span>next/now <span class="dot candidate"></span>candidate <span class="dot confirmed"></span>confirmed <span class="dot rejected"></span>rejected</div>"#
    );
    let _ = write!(
        h,
        r#"<div class="priors">priors revision {revision}: <b>{}</b>{}</div>"#,
        esc(uplink),
        if dirty { " · <b>painted, not sent</b>" } else { "" }
    );
    exports(&mut h, mission);
    if role != "operator" {
        if role != "share" {
            h.push_str(r#"<button data-action="logout">log out</button>"#);
        }
        return h;
    }
    h.push_str(r#"<div class="row">brush "#);
    for v in [0.0f32, 0.25, 0.5, 0.75, 1.0] {
        let _ = write!(
            h,
            r#"<button data-action="brush:{v}" class="{}" aria-pressed="{}">{:.0} %</button>"#,
            if (v - brush).abs() < 1e-6 { "on" } else { "" },
            (v - brush).abs() < 1e-6,
            v * 100.0
        );
    }
    for s in [1u32, 3] {
        let _ = write!(
            h,
            r#"<button data-action="size:{s}" class="{}">{s}x{s}</button>"#,
            if s == size { "on" } else { "" }
        );
    }
    h.push_str("</div>");
    let _ = write!(
        h,
        r#"<div class="row"><button data-action="send-priors" class="primary"{}>send priors to drone</button><label class="file">import GeoJSON<input type="file" id="import-geojson" accept=".json,.geojson,application/geo+json"></label></div>"#,
        if dirty { "" } else { " disabled" }
    );
    h.push_str(r#"<div class="row"><button data-action="cmd:pause">pause</button><button data-action="cmd:resume">resume</button><button data-action="cmd:return_home" class="danger">return home</button><button data-action="share">share link</button><button data-action="logout">log out</button></div>"#);
    h
}

/// The mission's exports for SAR mapping tools (CalTopo and SARTopo read GeoJSON and KML, GPS
/// units GPX): detections with their checks, the drone's path, the area. Everyone who sees
/// the map may take them, a share link too.
fn exports(h: &mut String, mission: i64) {
    h.push_str(r#"<div class="row">export"#);
    for (ext, name) in [("geojson", "GeoJSON"), ("kml", "KML"), ("gpx", "GPX")] {
        let _ = write!(h, r#" <a class="button" href="/api/missions/{mission}/export.{ext}" download>{name}</a>"#);
    }
    h.push_str("</div>");
}

/// How a field check's outcome reads on the map ([`proto::Outcome::label`]); one this UI does
/// not know, "checked".
pub fn outcome(o: &str) -> &'static str {
    proto::Outcome::parse(o).map_or("checked", proto::Outcome::label)
}

/// Unix seconds as the wall-clock time of a zone `utc_offset_min` minutes east of UTC (the
/// phone's), "14:05".
fn wall_clock(unix_s: f64, utc_offset_min: i32) -> String {
    if !unix_s.is_finite() || unix_s < 0.0 {
        return "?".into();
    }
    let t = (unix_s as i64 + i64::from(utc_offset_min) * 60).rem_euclid(86_400);
    format!("{:02}:{:02}", t / 3600, t / 60 % 60)
}

/// The card's field checks: the newest outcome with its history (times in the phone's zone,
/// `utc_offset_min`), and for an operator the buttons that log a new one (with the team's note).
fn checks(h: &mut String, d: &Value, operator: bool, utc_offset_min: i32) {
    let list = d["checks"].as_array().cloned().unwrap_or_default();
    if let Some(last) = list.last() {
        let _ = write!(
            h,
            r#"<p class="check {o}"><b>{}</b> · {} · {}</p>"#,
            outcome(last["outcome"].as_str().unwrap_or("")),
            esc(last["author"].as_str().unwrap_or("?")),
            wall_clock(last["created_at"].as_f64().unwrap_or(f64::NAN), utc_offset_min),
            o = esc(last["outcome"].as_str().unwrap_or(""))
        );
        h.push_str("<ul class=\"checks\">");
        for c in list.iter().rev() {
            let note = c["note"].as_str().unwrap_or("");
            let _ = write!(
                h,
                "<li>{} {}{}</li>",
                wall_clock(c["created_at"].as_f64().unwrap_or(f64::NAN), utc_offset_min),
                outcome(c["outcome"].as_str().unwrap_or("")),
                if note.is_empty() { String::new() } else { format!(": {}", esc(note)) }
            );
        }
        h.push_str("</ul>");
    }
    if operator {
        let key = format!("{}:{}", d["drone"].as_u64().unwrap_or(0), d["detection"].as_u64().unwrap_or(0));
        let _ = write!(
            h,
            r#"<div class="row"><input id="check-note" maxlength="500" placeholder="the team's word (optional)" aria-label="note"></div><div class="row"><button data-action="check:{key}:dispatched">team sent</button><button data-action="check:{key}:found" class="primary">person found</button><button data-action="check:{key}:not_found">nobody there</button></div>"#
        );
    }
}

/// The card of one detection (`GET /api/missions/{id}/detections/{drone}/{detection}`); an
/// operator also gets the field check's buttons. Wall-clock times are shown in the zone
/// `utc_offset_min` minutes east of UTC.
pub fn card(d: &Value, operator: bool, utc_offset_min: i32) -> String {
    let num = |k: &str| d[k].as_f64().unwrap_or(f64::NAN);
    let (lat, lon) = (num("lat"), num("lon"));
    let state = d["state"].as_str().unwrap_or("?");
    let mut h = String::new();
    let _ = write!(
        h,
        r#"<button data-action="close" class="close" aria-label="close">×</button><h2 class="{s}">{s} · {:.0} %</h2>"#,
        num("confidence") * 100.0,
        s = esc(state)
    );
    let coords = format!("{lat:.6}, {lon:.6}");
    let _ = write!(
        h,
        r#"<p class="coords">{c}</p><div class="row"><button data-action="copy:{c}">copy</button><a class="button" href="geo:{lat:.6},{lon:.6}">navigate</a><a class="button" href="https://www.openstreetmap.org/?mlat={lat:.6}&amp;mlon={lon:.6}#map=19/{lat:.6}/{lon:.6}" rel="noreferrer">map link</a><a class="button" href="{}" download>GPX</a></div>"#,
        esc(d["waypoint_url"].as_str().unwrap_or("#")),
        c = esc(&coords)
    );
    checks(&mut h, d, operator, utc_offset_min);
    // Confidence over the looks (the paper's re-sampling), as a small chart and a table.
    let samples = d["samples"].as_array().cloned().unwrap_or_default();
    if !samples.is_empty() {
        let pts: Vec<(f64, f64)> =
            samples.iter().enumerate().map(|(i, s)| (i as f64, s["confidence"].as_f64().unwrap_or(0.0))).collect();
        let n = (pts.len().max(2) - 1) as f64;
        let poly: Vec<String> = pts
            .iter()
            .map(|(i, c)| format!("{:.1},{:.1}", 10.0 + i / n * 180.0, 55.0 - c.clamp(0.0, 1.0) * 50.0))
            .collect();
        let _ = write!(
            h,
            r#"<svg class="history" viewBox="0 0 200 60" role="img" aria-label="confidence history"><line x1="10" y1="50" x2="190" y2="50" class="thr"/><polyline points="{}"/></svg><table><tr><th>look</th><th>mission time</th><th>confidence</th><th>verdict</th></tr>"#,
            poly.join(" ")
        );
        for s in &samples {
            let _ = write!(
                h,
                "<tr><td>{}</td><td>{}</td><td>{:.0} %</td><td>{}</td></tr>",
                s["sample"],
                esc(&clock(s["time_s"].as_f64().unwrap_or(f64::NAN))),
                s["confidence"].as_f64().unwrap_or(0.0) * 100.0,
                esc(s["verdict"].as_str().unwrap_or(""))
            );
        }
        h.push_str("</table>");
    }
    h.push_str(r#"<div class="images">"#);
    if let Some(t) = d["thumbnail_url"].as_str() {
        let _ = write!(
            h,
            r#"<figure><img src="{}" alt="integral image"><figcaption>integral</figcaption></figure>"#,
            esc(t)
        );
    }
    if let (Some(o), Some(e)) = (d["enhanced"]["original_url"].as_str(), d["enhanced"]["enhanced_url"].as_str()) {
        let _ = write!(
            h,
            r#"<figure><img src="{}" alt="region, drone poses"><figcaption>region</figcaption></figure><figure><img src="{}" alt="region, enhanced"><figcaption>enhanced</figcaption></figure>"#,
            esc(o),
            esc(e)
        );
    } else if d["evidence"].as_bool() == Some(true) {
        h.push_str("<p>enhancing…</p>");
    }
    h.push_str("</div>");
    h
}

/// The share link as URL and QR code (the server's SVG).
pub fn share(v: &Value) -> String {
    let url = esc(v["url"].as_str().unwrap_or(""));
    // The QR SVG comes from our own server, made from the URL alone.
    let qr = v["qr_svg"].as_str().unwrap_or("");
    let qr = if qr.starts_with("<?xml") || qr.starts_with("<svg") { qr } else { "" };
    format!(
        r#"<button data-action="close" class="close" aria-label="close">×</button><h2>team link (read-only, 24 h)</h2><div class="qr">{qr}</div><p class="coords">{url}</p><div class="row"><button data-action="copy:{url}">copy</button></div>"#
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn escapes_server_text() {
        assert_eq!(esc(r#"<img src=x onerror="a">&'"#), "&lt;img src=x onerror=&quot;a&quot;&gt;&amp;&#39;");
        let c = card(
            &json!({"state": "<b>", "lat": 48.3, "lon": 14.3, "confidence": 0.5, "waypoint_url": "\"x"}),
            false,
            0,
        );
        assert!(!c.contains("<b>") && c.contains("&lt;b&gt;") && c.contains("&quot;x"));
    }

    #[test]
    fn card_shows_history_images_and_navigation() {
        let d = json!({
            "state": "confirmed", "lat": 48.303712, "lon": 14.298822, "confidence": 0.51,
            "waypoint_url": "/api/missions/1/detections/5/1/waypoint.gpx",
            "thumbnail_url": "/t.png",
            "evidence": true,
            "enhanced": {"original_url": "/o.png", "enhanced_url": "/e.png"},
            "samples": [{"sample": 0, "time_s": 612.0, "confidence": 0.27, "verdict": "candidate"},
                        {"sample": 1, "time_s": 671.0, "confidence": 0.51, "verdict": "confirmed"}],
        });
        let c = card(&d, false, 0);
        assert!(c.contains("48.303712, 14.298822"));
        assert!(c.contains(r#"href="geo:48.303712,14.298822""#));
        assert!(c.contains("waypoint.gpx"));
        assert_eq!(c.matches("<tr>").count(), 3);
        assert!(c.contains("/t.png") && c.contains("/o.png") && c.contains("/e.png"));
        assert!(c.contains("polyline points=\"10.0,41.5 190.0,29.5\""), "{c}");
    }

    /// The newest check leads, the history follows newest first with the team's notes
    /// escaped; only an operator gets the buttons, naming the detection.
    #[test]
    fn card_shows_field_checks_and_operators_log_them() {
        let d = json!({
            "state": "confirmed", "lat": 48.3, "lon": 14.3, "confidence": 0.5, "drone": 5, "detection": 1,
            "checks": [
                {"outcome": "dispatched", "note": "team <2>", "author": "op", "created_at": 1_798_189_649.0},
                {"outcome": "found", "note": "", "author": "op", "created_at": 1_798_190_600.0},
            ],
        });
        // In a zone an hour east of UTC (Central Europe in winter).
        let c = card(&d, false, 60);
        assert!(c.contains(r#"<p class="check found"><b>person found</b> · op · 10:23</p>"#), "{c}");
        let (found, sent) =
            (c.find("<li>10:23 person found</li>").unwrap(), c.find("team sent: team &lt;2&gt;").unwrap());
        assert!(found < sent, "newest first: {c}");
        assert!(!c.contains("data-action=\"check:"), "no buttons for the team");
        let o = card(&d, true, 0);
        for outcome in ["dispatched", "found", "not_found"] {
            assert!(o.contains(&format!("data-action=\"check:5:1:{outcome}\"")), "{outcome}: {o}");
        }
        let none = card(&json!({"state": "candidate", "drone": 5, "detection": 2}), false, 0);
        assert!(!none.contains("class=\"check"), "no check yet: {none}");
        assert_eq!(outcome("later"), "checked");
        assert_eq!((wall_clock(30.0, -60), wall_clock(86_399.0, 90)), ("23:00".to_string(), "01:29".to_string()));
    }

    #[test]
    fn team_members_get_no_tools() {
        let t = tools(7, "team", 1.0, 1, false, 2, "acknowledged");
        assert!(!t.contains("send-priors") && !t.contains("cmd:") && t.contains("acknowledged"));
        let o = tools(7, "operator", 0.5, 3, true, 2, "queued");
        assert!(o.contains("send-priors") && !o.contains("send-priors\" class=\"primary\" disabled"));
        assert!(o.contains("cmd:return_home") && o.contains(r#"data-action="brush:0.5" class="on""#));
        assert!(tools(7, "operator", 1.0, 1, false, 2, "").contains("disabled"), "nothing to send");
        // The exports are everyone's, a share link's too.
        for role in ["team", "share", "operator"] {
            let h = tools(7, role, 1.0, 1, false, 2, "");
            for ext in ["geojson", "kml", "gpx"] {
                assert!(h.contains(&format!(r#"href="/api/missions/7/export.{ext}" download"#)), "{role} {ext}: {h}");
            }
        }
    }

    fn mode(m: &str) -> Doing<'_> {
        Doing { mode: Some(m), ended: None }
    }

    #[test]
    fn bar_and_ago() {
        assert_eq!(ago(12.0), "12 s");
        assert_eq!(ago(600.0), "10 min");
        assert_eq!((clock(612.0), clock(3725.0)), ("10:12".to_string(), "1:02:05".to_string()));
        let b = bar(
            true,
            Some(300.0),
            mode("return_home"),
            Some(71),
            2,
            Tally { detections: 3, confirmed: 1, found: 0 },
            &[],
        );
        assert!(b.contains("drone 5 min ago") && b.contains("71 %") && b.contains("2 queued"));
        assert!(b.contains(r#"<span class="bad">drone"#), "a stale contact is flagged");
        assert!(b.contains(r#"<span class="">flying home</span>"#), "{b}");
        assert!(b.contains("3 detections, 1 confirmed</span>"), "nothing found yet: {b}");
        let found =
            bar(true, Some(1.0), Doing::default(), None, 0, Tally { detections: 3, confirmed: 1, found: 1 }, &[]);
        assert!(found.contains(r#"1 confirmed, <b class="ok">1 found</b>"#), "{found}");
        assert!(bar(true, Some(1.0), mode("idle"), None, 0, Tally::default(), &[]).contains("search over"));
        assert!(
            bar(true, Some(1.0), mode("manual"), None, 0, Tally::default(), &[])
                .contains(r#"<span class="bad">pilot in control"#)
        );
        // A mode this UI does not know yet is shown as sent, escaped.
        assert!(bar(true, Some(1.0), mode("<new>"), None, 0, Tally::default(), &[]).contains("&lt;new&gt;"));
        let none = bar(false, None, Doing::default(), None, 0, Tally::default(), &[]);
        assert!(none.contains("offline") && none.contains("no contact yet"), "{none}");
        let warned = bar(true, None, Doing::default(), None, 0, Tally::default(), &[9, 12]);
        assert!(warned.contains("drone 9 sends but is in no mission") && warned.contains("drone 12 sends"), "{warned}");
    }

    #[test]
    fn only_a_new_confirmation_is_news() {
        let d = |state: &str| json!({"drone": 5, "detection": 1, "state": state, "confidence": 0.514});
        assert_eq!(
            confirmed_news(Some("candidate"), &d("confirmed")).as_deref(),
            Some("person confirmed: detection 5-1 (51 %), the red marker")
        );
        assert!(confirmed_news(None, &d("confirmed")).is_some(), "confirmed at its first report");
        assert_eq!(confirmed_news(Some("confirmed"), &d("confirmed")), None, "a check on it, or a resend");
        assert_eq!(confirmed_news(None, &d("candidate")), None);
        assert_eq!(confirmed_news(Some("candidate"), &d("rejected")), None);
        assert_eq!(confirmed_news(None, &json!({"state": "confirmed"})), None, "no id: nothing to say");
    }

    #[test]
    fn the_bar_says_why_a_search_ended() {
        let bar_of =
            |m: &str, ended| bar(true, Some(1.0), Doing { mode: Some(m), ended }, None, 0, Tally::default(), &[]);
        let home = bar_of("return_home", Some(("battery at its reserve", false)));
        assert!(home.contains(r#"<span class="">flying home: battery at its reserve</span>"#), "{home}");
        let blind = bar_of("landed", Some(("no usable camera frames", true)));
        assert!(
            blind.contains(r#"<span class="bad">landed: no usable camera frames</span>"#),
            "a fault is flagged: {blind}"
        );
        assert!(bar_of("idle", Some(("<b>", false))).contains("search over: &lt;b&gt;"), "escaped");
        // A new search under way: the end is an older flight's.
        let again = bar_of("scanning", Some(("area covered", false)));
        assert!(again.contains(r#"<span class="">scanning</span>"#) && !again.contains("area covered"), "{again}");
        assert!(!bar_of("manual", Some(("pilot took over", false))).contains("pilot in control:"), "said once");
    }
}
