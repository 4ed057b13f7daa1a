//! The HTML shell shared by the episode page and the dashboard: one file with the style, the
//! data (JSON in a `<script type="application/json">`, parsed by the page) and the script
//! inline.

use serde::Serialize;

const SHELL: &str = include_str!("shell.html");
/// The episode player.
pub const VIEW_JS: &str = include_str!("view.js");
/// The training dashboard.
pub const DASHBOARD_JS: &str = include_str!("dashboard.js");
const CSS: &str = include_str!("view.css");
/// Helpers both scripts use, prepended to each.
const COMMON_JS: &str = include_str!("common.js");

/// `s` with the characters that matter in HTML text replaced.
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The page: `title`, `data` as JSON for `script`.
pub fn html(title: &str, data: &impl Serialize, script: &str) -> String {
    // Numbers and strings only: serialising cannot fail. `</` would end the script element
    // early (a run path or policy name may contain it); `<\/` is the same JSON string.
    let json = serde_json::to_string(data)
        .unwrap_or_else(|_| "null".into())
        .replace("</", "<\\/");
    // One pass over the shell: a marker inside a value (a path naming `%SCRIPT%`) stays text.
    let mut out = String::with_capacity(SHELL.len() + CSS.len() + json.len() + script.len());
    let mut rest = SHELL;
    while let Some(at) = rest.find('%') {
        let (head, tail) = rest.split_at(at);
        out.push_str(head);
        let value = [
            ("%TITLE%", escape(title)),
            ("%CSS%", CSS.to_string()),
            ("%DATA%", json.clone()),
            ("%SCRIPT%", format!("{COMMON_JS}\n{script}")),
        ]
        .into_iter()
        .find(|(m, _)| tail.starts_with(m));
        match value {
            Some((m, v)) => {
                out.push_str(&v);
                rest = &tail[m.len()..];
            }
            None => {
                out.push('%');
                rest = &tail[1..];
            }
        }
    }
    out.push_str(rest);
    out
}
