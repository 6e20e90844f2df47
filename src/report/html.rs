//! The report as one self-contained HTML file: an embedded `minijinja` template, the plots as
//! inline SVG and the frame as a PNG data URI.

use super::{plots, ReportData, ReportError};
use minijinja::value::{Serde, Value};
use minijinja::Environment;

/// The template (embedded in the binary).
pub const TEMPLATE: &str = include_str!("report.html.j2");

/// Renders the report as HTML.
pub fn render(d: &ReportData) -> Result<String, ReportError> {
    let plots = plots(d)?;
    let mut env = Environment::new();
    // minijinja's HTML escaping also turns `/` into `&#x2f;`, which makes paths and data URIs
    // unreadable in the source; `&<>"'` are escaped, safe values (the SVGs) written as they are.
    env.set_formatter(|out, state, value| {
        if value.is_safe() {
            return minijinja::escape_formatter(out, state, value);
        }
        if value.is_undefined() || value.is_none() {
            return Ok(());
        }
        out.write_str(&escape(&value.to_string()))
            .map_err(|e| minijinja::Error::new(minijinja::ErrorKind::WriteFailure, e.to_string()))
    });
    env.add_template("report.html", TEMPLATE)
        .map_err(|e| ReportError::Html(e.to_string()))?;
    let t = env
        .get_template("report.html")
        .map_err(|e| ReportError::Html(e.to_string()))?;
    let frame_uri = d
        .frame
        .as_ref()
        .map(|f| Value::from_safe_string(format!("data:image/png;base64,{}", base64(&f.png))));
    let ctx = minijinja::context! {
        d => Value::from(Serde(d)),
        plots => Value::from(Serde(&plots)),
        frame_uri => frame_uri,
    };
    t.render(ctx).map_err(|e| ReportError::Html(e.to_string()))
}

/// Escapes `&`, `<`, `>`, `"` and `'` for HTML text and attributes.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Standard base64 (RFC 4648, with padding).
pub fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for k in 0..4 {
            if k <= c.len() {
                out.push(char::from(A[((n >> (18 - 6 * k)) & 63) as usize]));
            } else {
                out.push('=');
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::base64;

    #[test]
    fn base64_matches_rfc_4648_examples() {
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o);
        }
    }
}
