//! HTML text helpers shared by the page and its headline.

/// `s` as HTML text: the four characters that would end a text node or attribute escaped.
pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}
