//! The report as PDF through `typst` as a library: an embedded typst template reads the report
//! data as JSON and the plots as SVG files from an in-memory [`World`]; the fonts are
//! `typst-assets`' (Libertinus Serif, New Computer Modern, DejaVu Sans Mono) compiled into the
//! binary, so the PDF looks the same on every machine and needs no system font.

use super::{plots, ReportData, ReportError};
use std::collections::HashMap;
use std::sync::OnceLock;
use typst::diag::{FileError, FileResult, SourceDiagnostic};
use typst::foundations::{Bytes, Datetime};
use typst::syntax::{FileId, RootedPath, Source, VirtualPath, VirtualRoot};
use typst::text::{Font, FontBook};
use typst::utils::LazyHash;
use typst::{Library, LibraryExt, World};

/// The typst template (embedded in the binary).
pub const TEMPLATE: &str = include_str!("report.typ");

/// The embedded fonts and their book, loaded once.
fn fonts() -> &'static (LazyHash<FontBook>, Vec<Font>) {
    static FONTS: OnceLock<(LazyHash<FontBook>, Vec<Font>)> = OnceLock::new();
    FONTS.get_or_init(|| {
        let fonts: Vec<Font> = typst_assets::fonts()
            .flat_map(|data| Font::iter(Bytes::new(data)))
            .collect();
        (LazyHash::new(FontBook::from_fonts(&fonts)), fonts)
    })
}

fn library() -> &'static LazyHash<Library> {
    static LIB: OnceLock<LazyHash<Library>> = OnceLock::new();
    LIB.get_or_init(|| LazyHash::new(Library::builder().build()))
}

/// A file id of the project root (`/name`).
fn file_id(name: &str) -> Result<FileId, ReportError> {
    let vpath = VirtualPath::new(format!("/{name}"))
        .map_err(|e| ReportError::Pdf(format!("file name {name}: {e:?}")))?;
    Ok(RootedPath::new(VirtualRoot::Project, vpath).intern())
}

/// The in-memory world the template is compiled in: the template, `data.json`, the plots and
/// the frame; nothing is read from disk.
struct ReportWorld {
    main: Source,
    files: HashMap<FileId, Bytes>,
}

impl World for ReportWorld {
    fn library(&self) -> &LazyHash<Library> {
        library()
    }

    fn book(&self) -> &LazyHash<FontBook> {
        &fonts().0
    }

    fn main(&self) -> FileId {
        self.main.id()
    }

    fn source(&self, id: FileId) -> FileResult<Source> {
        if id == self.main.id() {
            Ok(self.main.clone())
        } else {
            Err(FileError::NotSource)
        }
    }

    fn file(&self, id: FileId) -> FileResult<Bytes> {
        if id == self.main.id() {
            return Ok(Bytes::from_string(self.main.text().to_string()));
        }
        self.files
            .get(&id)
            .cloned()
            .ok_or_else(|| FileError::NotFound(id.vpath().get_without_slash().into()))
    }

    fn font(&self, index: usize) -> Option<Font> {
        fonts().1.get(index).cloned()
    }

    fn today(&self, _offset: Option<typst::foundations::Duration>) -> Option<Datetime> {
        // The template prints the report's own time stamp; it never asks for today.
        None
    }
}

fn diagnostics(d: &[SourceDiagnostic]) -> String {
    d.iter()
        .map(|d| {
            let hints: Vec<String> = d.hints.iter().map(|h| h.v.to_string()).collect();
            if hints.is_empty() {
                d.message.to_string()
            } else {
                format!("{} (hint: {})", d.message, hints.join("; "))
            }
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// Renders the report as PDF bytes.
pub fn render(d: &ReportData) -> Result<Vec<u8>, ReportError> {
    let plots = plots(d)?;
    let mut files = HashMap::new();
    let json = serde_json::to_vec(d).map_err(|e| ReportError::Data(e.to_string()))?;
    files.insert(file_id("data.json")?, Bytes::new(json));
    for (name, svg) in [
        ("lead.svg", &plots.lead),
        ("cumulative.svg", &plots.cumulative),
        ("pitch_diameter.svg", &plots.pitch_diameter),
        ("height.svg", &plots.height),
        ("walls.svg", &plots.walls),
    ] {
        if let Some(svg) = svg {
            files.insert(file_id(name)?, Bytes::from_string(svg.clone()));
        }
    }
    if let Some(f) = &d.frame {
        files.insert(file_id("frame.png")?, Bytes::new(f.png.clone()));
    }
    let world = ReportWorld {
        main: Source::new(file_id("report.typ")?, TEMPLATE.to_string()),
        files,
    };
    let doc: typst_layout::PagedDocument = typst::compile(&world)
        .output
        .map_err(|e| ReportError::Pdf(diagnostics(&e)))?;
    typst_pdf::pdf(&doc, &typst_pdf::PdfOptions::default())
        .map_err(|e| ReportError::Pdf(diagnostics(&e)))
}
