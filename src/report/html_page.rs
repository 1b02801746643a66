//! A self-contained HTML page: inline CSS, pictures as `data:image/png;base64,…` URIs, tables,
//! no network and no other file. A small inline script records on `<body>` once the page has
//! loaded how many pictures it holds (`data-images`) and how many failed to decode
//! (`data-broken-images`, pictures whose `naturalWidth` is 0), for checks in a headless browser.

use super::base64;

/// Text with `& < > "` escaped for HTML.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for ch in text.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            c => out.push(c),
        }
    }
    out
}

/// A table: a header row and rows of cells (plain text, escaped when written).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Table {
    pub header: Vec<String>,
    pub rows: Vec<Vec<String>>,
}

impl Table {
    pub fn new(header: &[&str]) -> Self {
        Table { header: header.iter().map(|s| s.to_string()).collect(), rows: Vec::new() }
    }

    pub fn row(&mut self, cells: Vec<String>) -> &mut Self {
        self.rows.push(cells);
        self
    }

    /// Two-column key/value table.
    pub fn key_values(pairs: &[(&str, String)]) -> Self {
        Table { header: vec![], rows: pairs.iter().map(|(k, v)| vec![k.to_string(), v.clone()]).collect() }
    }

    fn html(&self) -> String {
        let mut s = String::from("<table>");
        if !self.header.is_empty() {
            s.push_str("<tr>");
            for h in &self.header {
                s.push_str(&format!("<th>{}</th>", escape(h)));
            }
            s.push_str("</tr>");
        }
        for r in &self.rows {
            s.push_str("<tr>");
            for c in r {
                s.push_str(&format!("<td>{}</td>", escape(c)));
            }
            s.push_str("</tr>");
        }
        s.push_str("</table>");
        s
    }
}

/// The page being built: a title and sections of figures, tables and notes.
#[derive(Debug, Clone, Default)]
pub struct HtmlPage {
    title: String,
    body: String,
    figures: usize,
}

const STYLE: &str = "body{font-family:sans-serif;margin:16px 24px;color:#222;max-width:1900px}\
h1{font-size:22px}h2{font-size:18px;border-bottom:1px solid #bbb;padding-bottom:3px;margin-top:28px}\
.figs{display:flex;flex-wrap:wrap;gap:14px;align-items:flex-start}\
figure{margin:0;border:1px solid #ddd;padding:6px;background:#fafafa;display:table}\
figure img{display:block;max-width:900px;height:auto}figcaption{font-size:12px;display:table-caption;caption-side:bottom;padding:4px 6px;border:1px solid #ddd;border-top:0;background:#fafafa}\
table{border-collapse:collapse;font-size:12px;margin:4px 0}td,th{border:1px solid #ccc;padding:2px 6px;text-align:left}\
th{background:#eee}.note{font-size:13px;color:#664;font-style:italic}.swatch{display:inline-block;width:12px;height:12px}";

const SCRIPT: &str = "window.addEventListener('load',function(){var im=document.images,b=0;\
for(var i=0;i<im.length;i++){if(!im[i].complete||im[i].naturalWidth===0){b++;}}\
document.body.setAttribute('data-images',String(im.length));\
document.body.setAttribute('data-broken-images',String(b));});";

impl HtmlPage {
    pub fn new(title: &str) -> Self {
        HtmlPage { title: title.into(), body: String::new(), figures: 0 }
    }

    /// A section heading.
    pub fn section(&mut self, title: &str) {
        self.body.push_str(&format!("<h2>{}</h2>\n", escape(title)));
    }

    /// A paragraph of plain text.
    pub fn paragraph(&mut self, text: &str) {
        self.body.push_str(&format!("<p>{}</p>\n", escape(text)));
    }

    /// A note in italics (a missing input, what a figure is drawn from).
    pub fn note(&mut self, text: &str) {
        self.body.push_str(&format!("<p class=\"note\">{}</p>\n", escape(text)));
    }

    pub fn table(&mut self, table: &Table) {
        self.body.push_str(&table.html());
        self.body.push('\n');
    }

    /// Opens a row of figures; [`HtmlPage::end_figures`] closes it.
    pub fn begin_figures(&mut self) {
        self.body.push_str("<div class=\"figs\">\n");
    }

    pub fn end_figures(&mut self) {
        self.body.push_str("</div>\n");
    }

    /// A figure: the PNG embedded, its id (`data-figure`), a caption and a table of its numbers.
    pub fn figure(&mut self, id: &str, png: &[u8], alt: &str, caption: &str, numbers: Option<&Table>) {
        self.figures += 1;
        self.body.push_str(&format!(
            "<figure id=\"{id}\"><img data-figure=\"{id}\" alt=\"{}\" src=\"data:image/png;base64,{}\">\
             <figcaption>{}{}</figcaption></figure>\n",
            escape(alt),
            base64::encode(png),
            escape(caption),
            numbers.map(Table::html).unwrap_or_default(),
            id = escape(id),
        ));
    }

    /// The number of figures added.
    pub fn figure_count(&self) -> usize {
        self.figures
    }

    /// The whole page.
    pub fn finish(&self) -> String {
        format!(
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{t}</title>\
             <style>{STYLE}</style><script>{SCRIPT}</script></head>\n<body data-figures=\"{n}\">\n<h1>{t}</h1>\n{}</body></html>\n",
            self.body,
            t = escape(&self.title),
            n = self.figures,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn page_escapes_text_and_embeds_figures() {
        let mut p = HtmlPage::new("a < b");
        p.section("R & D");
        let mut t = Table::new(&["k"]);
        t.row(vec!["\"1\"".into()]);
        p.figure("f1", &[1, 2, 3], "alt", "cap", Some(&t));
        let html = p.finish();
        assert!(html.contains("<title>a &lt; b</title>") && html.contains("<h2>R &amp; D</h2>"));
        assert!(html.contains("src=\"data:image/png;base64,AQID\""));
        assert!(html.contains("<td>&quot;1&quot;</td>"));
        assert_eq!(p.figure_count(), 1);
        assert!(html.contains("data-figures=\"1\""));
        assert!(!html.contains("http"));
    }
}
