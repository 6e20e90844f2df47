//! The operator station's HTTP side (`threadgauge serve`, docs/api.md): axum on its own
//! single-threaded tokio runtime, the one embedded page (plain HTML, JS and CSS), the state as
//! Server-Sent Events, the live frame as JPEG pulled by each client when it is ready (one in
//! flight per client, the newest wins), commands as POSTs under `/api/`, the token and the
//! two roles. Everything it shows and accepts is the app layer's (`app::session`).

use crate::app::inspect::{self, Disposition, Filter, Verdict, VerificationRecord};
use crate::app::report::{self, ReportAppError, ReportFormat};
use crate::app::session::{
    Command, LaserMode, LiveCapture, Role, Session, SessionError, StartInspection,
};
use axum::body::Bytes;
use axum::extract::{Path as UrlPath, Query, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, Method, StatusCode};
use axum::middleware::{self, Next};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

const PAGE: &str = include_str!("page.html");
const SCRIPT: &str = include_str!("app.js");
const STYLE: &str = include_str!("style.css");

/// Environment variable that makes the server demand the token even on a loopback address
/// (a test hook, docs/api.md).
pub const REQUIRE_TOKEN_ENV: &str = "THREADGAUGE_STATION_REQUIRE_TOKEN";

/// Errors of the server.
#[derive(Debug, thiserror::Error)]
pub enum StationError {
    /// Bad options.
    #[error("{0}")]
    Options(String),
    /// The socket.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The cause.
        source: std::io::Error,
    },
}

/// Options of the server.
#[derive(Debug, Clone, PartialEq)]
pub struct ServeOptions {
    /// Address to listen on (port 0: any free port; the bound one is returned).
    pub bind: SocketAddr,
    /// The operator token (required on any address but loopback).
    pub token: Option<String>,
    /// The engineer token (overrides, calibrations, verifications).
    pub engineer_token: Option<String>,
}

/// Whether the token is demanded on every request for this bind address.
pub fn token_required(bind: &SocketAddr) -> bool {
    !bind.ip().is_loopback() || std::env::var_os(REQUIRE_TOKEN_ENV).is_some_and(|v| v == "1")
}

/// A running server.
pub struct Server {
    /// The address it listens on.
    pub addr: SocketAddr,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Server {
    /// Stops accepting, closes the connections and waits for the runtime's thread.
    pub fn stop(mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct App {
    session: Arc<Session>,
    opts: ServeOptions,
    required: bool,
    /// The last frame encoded (the capture itself: sequence numbers restart with each live run).
    jpeg: Mutex<Option<(Arc<LiveCapture>, Arc<String>)>>,
    closing: AtomicBool,
}

/// An error as the API answers it: a status and `{"format_version", "error", "status"}`.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    message: String,
}

#[derive(Serialize)]
struct ErrorDoc<'a> {
    format_version: u32,
    status: u16,
    error: &'a str,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> ApiError {
        ApiError {
            status,
            message: message.into(),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let doc = ErrorDoc {
            format_version: crate::app::output::format_version(),
            status: self.status.as_u16(),
            error: &self.message,
        };
        (self.status, Json(doc)).into_response()
    }
}

impl From<SessionError> for ApiError {
    fn from(e: SessionError) -> ApiError {
        let status = match &e {
            SessionError::Invalid(_) => StatusCode::BAD_REQUEST,
            SessionError::Busy(_) => StatusCode::CONFLICT,
            SessionError::Refused(_) => StatusCode::FORBIDDEN,
            SessionError::NotFound(_) => StatusCode::NOT_FOUND,
            SessionError::Device(_) | SessionError::Stopped => StatusCode::INTERNAL_SERVER_ERROR,
        };
        ApiError::new(status, e.to_string())
    }
}

impl From<inspect::InspectError> for ApiError {
    fn from(e: inspect::InspectError) -> ApiError {
        SessionError::from(e).into()
    }
}

type ApiResult<T> = Result<T, ApiError>;

/// Parses a JSON body into `T`, naming what is wrong.
fn body<T: serde::de::DeserializeOwned>(what: &str, bytes: &Bytes) -> ApiResult<T> {
    if bytes.is_empty() {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("{what}: the body is empty; expected a JSON object (docs/api.md)"),
        ));
    }
    serde_json::from_slice(bytes).map_err(|e| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("{what}: malformed JSON body: {e} (docs/api.md)"),
        )
    })
}

/// Runs `f` on the blocking pool (devices and the store are synchronous).
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, SessionError> + Send + 'static,
) -> ApiResult<T> {
    match tokio::task::spawn_blocking(f).await {
        Ok(r) => r.map_err(ApiError::from),
        Err(e) => Err(ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("the request's task failed: {e}"),
        )),
    }
}

/// Starts the server on its own thread (a single-threaded tokio runtime); returns once it
/// listens.
pub fn start(session: Arc<Session>, opts: ServeOptions) -> Result<Server, StationError> {
    let required = token_required(&opts.bind);
    if required && opts.token.is_none() {
        return Err(StationError::Options(format!(
            "--bind {}: any address but loopback needs the operator token ([station] token in \
             the config file)",
            opts.bind
        )));
    }
    for (k, t) in [
        ("token", &opts.token),
        ("engineer_token", &opts.engineer_token),
    ] {
        if let Some(t) = t {
            if t.len() < 16 {
                return Err(StationError::Options(format!(
                    "station.{k}: at least 16 characters"
                )));
            }
        }
    }
    let listener = std::net::TcpListener::bind(opts.bind).map_err(|source| StationError::Io {
        what: format!("binding {}", opts.bind),
        source,
    })?;
    listener
        .set_nonblocking(true)
        .map_err(|source| StationError::Io {
            what: "setting the socket non-blocking".into(),
            source,
        })?;
    let addr = listener.local_addr().map_err(|source| StationError::Io {
        what: "reading the bound address".into(),
        source,
    })?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .thread_name("tg-http")
        .build()
        .map_err(|source| StationError::Io {
            what: "starting the HTTP runtime".into(),
            source,
        })?;
    let app = Arc::new(App {
        session,
        opts,
        required,
        jpeg: Mutex::new(None),
        closing: AtomicBool::new(false),
    });
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let router = router(app.clone());
    let thread = std::thread::Builder::new()
        .name("tg-http".into())
        .spawn(move || {
            runtime.block_on(async move {
                let listener = match tokio::net::TcpListener::from_std(listener) {
                    Ok(l) => l,
                    Err(e) => {
                        tracing::error!("station: {e}");
                        return;
                    }
                };
                let closing = app.clone();
                let served = axum::serve(listener, router)
                    .with_graceful_shutdown(async move {
                        let _ = rx.await;
                        closing.closing.store(true, Ordering::Release);
                    })
                    .await;
                if let Err(e) = served {
                    tracing::error!("station: {e}");
                }
            });
        })
        .map_err(|source| StationError::Io {
            what: "starting the HTTP thread".into(),
            source,
        })?;
    Ok(Server {
        addr,
        shutdown: Some(tx),
        thread: Some(thread),
    })
}

fn router(app: Arc<App>) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/app.js", get(script))
        .route("/style.css", get(style))
        .route("/api/state", get(state))
        .route("/api/events", get(events))
        .route("/api/frame", get(frame))
        .route("/api/laser", post(laser))
        .route("/api/exposure", post(exposure))
        .route("/api/stage", get(stage_status))
        .route("/api/stage/home", post(stage_home))
        .route("/api/stage/move", post(stage_move))
        .route("/api/grab", post(grab))
        .route("/api/admission", get(admission))
        .route("/api/inspections", get(list).post(start_inspection))
        .route("/api/inspections/stop", post(stop_inspection))
        .route("/api/inspections/{id}", get(show))
        .route("/api/inspections/{id}/report", get(report))
        .route("/api/inspections/{id}/disposition", post(dispose))
        .route("/api/spc/{element}", get(spc))
        .route("/api/verifications", post(add_verification))
        .route("/api/calibrations", post(add_calibration))
        .fallback(unknown)
        .method_not_allowed_fallback(not_allowed)
        .layer(middleware::from_fn_with_state(app.clone(), auth))
        .with_state(app)
}

/// The role of a request, from the token it carries.
#[derive(Debug, Clone, Copy)]
struct Caller(Role);

fn token_of(headers: &HeaderMap, query: Option<&str>) -> Option<String> {
    if let Some(v) = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
    {
        if let Some(t) = v.strip_prefix("Bearer ") {
            return Some(t.trim().to_string());
        }
    }
    if let Some(v) = headers
        .get("x-threadgauge-token")
        .and_then(|v| v.to_str().ok())
    {
        return Some(v.trim().to_string());
    }
    if let Some(q) = query {
        for kv in q.split('&') {
            if let Some(t) = kv.strip_prefix("token=") {
                return Some(t.to_string());
            }
        }
    }
    let cookies = headers.get(header::COOKIE).and_then(|v| v.to_str().ok())?;
    cookies
        .split(';')
        .find_map(|c| c.trim().strip_prefix("tg_token=").map(str::to_string))
}

/// Compares in time independent of where the strings differ.
fn same(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

async fn auth(State(app): State<Arc<App>>, mut req: Request, next: Next) -> Response {
    let given = token_of(req.headers(), req.uri().query());
    let from_query = req
        .uri()
        .query()
        .is_some_and(|q| q.split('&').any(|kv| kv.starts_with("token=")));
    let engineer = match (&given, &app.opts.engineer_token) {
        (Some(g), Some(e)) => same(g, e),
        _ => false,
    };
    let operator = match (&given, &app.opts.token) {
        (Some(g), Some(t)) => same(g, t),
        _ => false,
    };
    if app.required && !engineer && !operator {
        let why = if given.is_some() {
            "wrong token"
        } else {
            "this station is not on loopback: every request needs the token (Authorization: \
             Bearer TOKEN, or ?token=TOKEN once in the page's address)"
        };
        return ApiError::new(StatusCode::UNAUTHORIZED, why).into_response();
    }
    if !app.required && given.is_some() && !engineer && !operator {
        return ApiError::new(StatusCode::UNAUTHORIZED, "wrong token").into_response();
    }
    let role = if engineer {
        Role::Engineer
    } else {
        Role::Operator
    };
    req.extensions_mut().insert(Caller(role));
    let mut resp = next.run(req).await;
    if from_query {
        // The page was opened with ?token=: its own requests (images, the event stream) carry
        // it as a cookie from then on.
        if let Some(t) = given {
            if let Ok(v) =
                HeaderValue::from_str(&format!("tg_token={t}; Path=/; HttpOnly; SameSite=Strict"))
            {
                resp.headers_mut().append(header::SET_COOKIE, v);
            }
        }
    }
    resp
}

fn role_of(req_ext: Option<axum::Extension<Caller>>) -> Role {
    req_ext.map_or(Role::Operator, |c| c.0 .0)
}

fn engineer_only(role: Role, what: &str) -> ApiResult<()> {
    if role == Role::Engineer {
        Ok(())
    } else {
        Err(ApiError::new(
            StatusCode::FORBIDDEN,
            format!("{what} is the engineer's: send the engineer token"),
        ))
    }
}

async fn page() -> Response {
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], PAGE).into_response()
}

async fn script() -> Response {
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        SCRIPT,
    )
        .into_response()
}

async fn style() -> Response {
    ([(header::CONTENT_TYPE, "text/css; charset=utf-8")], STYLE).into_response()
}

async fn unknown(method: Method, uri: axum::http::Uri) -> ApiError {
    let path = uri.path();
    if path.starts_with("/api/") {
        ApiError::new(
            StatusCode::NOT_FOUND,
            format!("unknown command or resource: {method} {path} (docs/api.md lists them)"),
        )
    } else {
        ApiError::new(StatusCode::NOT_FOUND, format!("no page {path}"))
    }
}

async fn not_allowed(method: Method, uri: axum::http::Uri) -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        format!(
            "{method} {}: not allowed here (commands are POSTs, reads are GETs; docs/api.md)",
            uri.path()
        ),
    )
}

async fn state(State(app): State<Arc<App>>) -> Response {
    Json(app.session.state()).into_response()
}

/// The SSE `frame` event: the last frame's number, latency and live figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameEvent {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    pub format_version: u32,
    /// Sequence number of the last frame.
    pub seq: u64,
    /// Frames delivered by the live loop since the server started.
    pub frames: u64,
    /// Host latency of that frame, µs.
    pub latency_us: Option<f64>,
}

async fn events(State(app): State<Arc<App>>) -> Response {
    struct Cursor {
        app: Arc<App>,
        version: Option<u64>,
        frames: u64,
        queue: std::collections::VecDeque<Event>,
    }
    let start = Cursor {
        app,
        version: None,
        frames: u64::MAX,
        queue: Default::default(),
    };
    let stream = futures_util::stream::unfold(start, |mut c| async move {
        loop {
            if let Some(e) = c.queue.pop_front() {
                return Some((Ok::<Event, std::convert::Infallible>(e), c));
            }
            if c.app.closing.load(Ordering::Acquire) {
                return None;
            }
            if c.version.is_some() {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            let v = c.app.session.version();
            if c.version != Some(v) {
                c.version = Some(v);
                let s = c.app.session.state();
                if let Ok(e) = Event::default().event("state").json_data(&s) {
                    c.queue.push_back(e);
                }
            }
            let frames = c.app.session.live().frames();
            if frames != c.frames {
                c.frames = frames;
                let s = c.app.session.state();
                let fe = FrameEvent {
                    format_version: crate::app::output::format_version(),
                    seq: s.live.last_frame.unwrap_or(0),
                    frames,
                    latency_us: s.live.latency_us,
                };
                if let Ok(e) = Event::default().event("frame").json_data(&fe) {
                    c.queue.push_back(e);
                }
            }
        }
    });
    Sse::new(stream)
        .keep_alive(KeepAlive::new().interval(Duration::from_secs(10)))
        .into_response()
}

/// The live view's frame (`GET /api/frame`): the JPEG and what is drawn over it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameDoc {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    pub format_version: u32,
    /// Frame sequence number.
    pub seq: u64,
    /// Sensor size, pixels.
    pub sensor: (u32, u32),
    /// Image size, pixels (the sensor downscaled).
    pub size: (u32, u32),
    /// The image: `data:image/jpeg;base64,...`.
    pub jpeg: String,
    /// Histogram of the sampled pixels (64 bins over 8-bit DN).
    pub histogram: Vec<u32>,
    /// Fraction of the sampled pixels at full scale.
    pub saturated_fraction: f64,
    /// Centrelines, image pixels.
    pub lines: Vec<crate::app::session::LiveLine>,
    /// Wall profiles and the fitted form.
    pub profiles: Vec<crate::app::session::WallProfile>,
    /// The frame's measurement.
    pub report: Option<crate::app::measure::FrameReport>,
    /// Laser during the exposure.
    pub laser: String,
    /// Exposure, µs.
    pub exposure_us: f64,
}

fn encode(c: &LiveCapture) -> Result<String, String> {
    use base64::Engine;
    let mut buf = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 80)
        .encode(&c.grey, c.small.0, c.small.1, image::ExtendedColorType::L8)
        .map_err(|e| e.to_string())?;
    Ok(format!(
        "data:image/jpeg;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(&buf)
    ))
}

async fn frame(
    State(app): State<Arc<App>>,
    Query(q): Query<HashMap<String, String>>,
) -> ApiResult<Response> {
    let after = match q.get("after") {
        None => None,
        Some(a) => Some(a.parse::<u64>().map_err(|_| {
            ApiError::new(
                StatusCode::BAD_REQUEST,
                format!("after={a:?}: expected a frame number"),
            )
        })?),
    };
    // A client that has a frame gets the next one no sooner than 100 ms later: the live view
    // is for eyes (10 fps per client at most), and every frame copied, encoded and sent takes
    // the two cores from the rig loop (docs/api.md, "Performance with clients").
    if after.is_some() {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let live = app.session.live();
    live.want();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    let cap = loop {
        match live.latest() {
            Some(c) if after.is_none_or(|a| c.seq > a) => break c,
            _ => {}
        }
        if tokio::time::Instant::now() >= deadline || app.closing.load(Ordering::Acquire) {
            return Ok(StatusCode::NO_CONTENT.into_response());
        }
        live.want();
        tokio::time::sleep(Duration::from_millis(15)).await;
    };
    let cached = app.jpeg.lock().ok().and_then(|g| {
        g.as_ref()
            .filter(|(c, _)| Arc::ptr_eq(c, &cap))
            .map(|(_, j)| j.clone())
    });
    let jpeg = match cached {
        Some(j) => j,
        None => {
            let c = cap.clone();
            let j = tokio::task::spawn_blocking(move || encode(&c))
                .await
                .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?
                .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e))?;
            let j = Arc::new(j);
            if let Ok(mut g) = app.jpeg.lock() {
                *g = Some((cap.clone(), j.clone()));
            }
            j
        }
    };
    let doc = FrameDoc {
        format_version: crate::app::output::format_version(),
        seq: cap.seq,
        sensor: cap.full,
        size: cap.small,
        jpeg: (*jpeg).clone(),
        histogram: cap.histogram.clone(),
        saturated_fraction: if cap.sampled > 0 {
            f64::from(cap.saturated) / f64::from(cap.sampled)
        } else {
            0.0
        },
        lines: cap.lines.clone(),
        profiles: cap.profiles.clone(),
        report: cap.report.clone(),
        laser: format!("{:?}", cap.laser).to_lowercase(),
        exposure_us: cap.exposure_us,
    };
    Ok(([(header::CACHE_CONTROL, "no-store")], Json(doc)).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LaserBody {
    mode: String,
}

async fn laser(State(app): State<Arc<App>>, b: Bytes) -> ApiResult<Response> {
    let l: LaserBody = body("POST /api/laser", &b)?;
    let mode = LaserMode::parse(&l.mode)?;
    let s = app.session.clone();
    let st = blocking(move || s.command(Command::Laser(mode))).await?;
    Ok(Json(st).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ExposureBody {
    exposure_us: Option<f64>,
}

async fn exposure(State(app): State<Arc<App>>, b: Bytes) -> ApiResult<Response> {
    let e: ExposureBody = body("POST /api/exposure", &b)?;
    let s = app.session.clone();
    let st = blocking(move || s.command(Command::Exposure(e.exposure_us))).await?;
    Ok(Json(st).into_response())
}

async fn stage_status(State(app): State<Arc<App>>) -> ApiResult<Response> {
    let s = app.session.clone();
    Ok(Json(blocking(move || s.stage_status()).await?).into_response())
}

async fn stage_home(State(app): State<Arc<App>>) -> ApiResult<Response> {
    let s = app.session.clone();
    Ok(Json(blocking(move || s.stage_home()).await?).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MoveBody {
    z_mm: f64,
}

async fn stage_move(State(app): State<Arc<App>>, b: Bytes) -> ApiResult<Response> {
    let m: MoveBody = body("POST /api/stage/move", &b)?;
    let s = app.session.clone();
    Ok(Json(blocking(move || s.stage_move(m.z_mm)).await?).into_response())
}

/// The answer to `POST /api/grab`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GrabDoc {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    pub format_version: u32,
    /// The PNG written (full resolution).
    pub file: String,
}

async fn grab(State(app): State<Arc<App>>) -> ApiResult<Response> {
    let s = app.session.clone();
    let p = blocking(move || s.grab(Duration::from_secs(5))).await?;
    Ok(Json(GrabDoc {
        format_version: crate::app::output::format_version(),
        file: p.display().to_string(),
    })
    .into_response())
}

async fn admission(State(app): State<Arc<App>>) -> ApiResult<Response> {
    let s = app.session.clone();
    Ok(Json(blocking(move || s.refresh_admission()).await?).into_response())
}

async fn start_inspection(
    State(app): State<Arc<App>>,
    caller: Option<axum::Extension<Caller>>,
    b: Bytes,
) -> ApiResult<Response> {
    let req: StartInspection = body("POST /api/inspections", &b)?;
    let role = role_of(caller);
    let s = app.session.clone();
    let job = blocking(move || s.start_inspection(req, role)).await?;
    Ok((StatusCode::ACCEPTED, Json(job)).into_response())
}

async fn stop_inspection(State(app): State<Arc<App>>) -> ApiResult<Response> {
    app.session.stop_inspection()?;
    Ok(Json(app.session.state()).into_response())
}

async fn list(
    State(app): State<Arc<App>>,
    Query(q): Query<HashMap<String, String>>,
) -> ApiResult<Response> {
    let mut f = Filter {
        last: Some(100),
        ..Filter::default()
    };
    for (k, v) in &q {
        let v = v.trim();
        if v.is_empty() {
            continue;
        }
        match k.as_str() {
            "joint" => f.joint = Some(v.to_string()),
            "rig" => f.rig = Some(v.to_string()),
            "verdict" => {
                f.verdict = Some(Verdict::parse(v).ok_or_else(|| {
                    ApiError::new(
                        StatusCode::BAD_REQUEST,
                        format!("verdict={v:?}: expected pass, fail or incomplete"),
                    )
                })?)
            }
            "since" => f.since = Some(inspect::parse_since(v).map_err(ApiError::from)?),
            "last" => {
                f.last = Some(v.parse::<usize>().ok().filter(|n| *n > 0).ok_or_else(|| {
                    ApiError::new(
                        StatusCode::BAD_REQUEST,
                        format!("last={v:?}: expected a count of at least 1"),
                    )
                })?)
            }
            "all" => f.include_superseded = v == "true" || v == "1",
            _ => {
                return Err(ApiError::new(
                    StatusCode::BAD_REQUEST,
                    format!(
                        "unknown filter {k:?}: expected joint, verdict, since, rig, last or all"
                    ),
                ))
            }
        }
    }
    let s = app.session.clone();
    let rows = blocking(move || {
        let db = s.db()?.to_path_buf();
        Ok(inspect::list(&db, &f)?)
    })
    .await?;
    let v = serde_json::to_value(inspect::export_doc(&rows))
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
    Ok(Json(v).into_response())
}

fn check_id(id: &str) -> ApiResult<()> {
    if id.len() < 4 || id.len() > 36 || !id.chars().all(|c| c.is_ascii_hexdigit() || c == '-') {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("inspection id {id:?}: expected its UUID or a unique prefix of 4+ hex digits"),
        ));
    }
    Ok(())
}

async fn show(State(app): State<Arc<App>>, UrlPath(id): UrlPath<String>) -> ApiResult<Response> {
    check_id(&id)?;
    let s = app.session.clone();
    let v = blocking(move || {
        let db = s.db()?.to_path_buf();
        let rec = inspect::show(&db, &id)?;
        serde_json::to_value(inspect::doc(&rec)).map_err(|e| SessionError::Device(e.to_string()))
    })
    .await?;
    Ok(Json(v).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ReportQuery {
    #[serde(default)]
    format: Option<String>,
}

/// The inspection's report (`app::report`, as `threadgauge report` writes it): HTML by default,
/// `?format=pdf` for the PDF.
async fn report(
    State(app): State<Arc<App>>,
    UrlPath(id): UrlPath<String>,
    Query(q): Query<ReportQuery>,
) -> ApiResult<Response> {
    check_id(&id)?;
    let (format, mime) = match q.format.as_deref() {
        None | Some("html") => (ReportFormat::Html, "text/html; charset=utf-8"),
        Some("pdf") => (ReportFormat::Pdf, "application/pdf"),
        Some(f) => {
            return Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                format!("format {f:?}: expected html or pdf"),
            ))
        }
    };
    let s = app.session.clone();
    let bytes = blocking(move || {
        let db = s.db()?.to_path_buf();
        report::render(&db, &id, format)
            .map(|r| r.bytes)
            .map_err(|e| match e {
                ReportAppError::Store(crate::app::inspect::StoreError::NotFound(m)) => {
                    SessionError::NotFound(m)
                }
                e => SessionError::Device(e.to_string()),
            })
    })
    .await?;
    let mut resp = bytes.into_response();
    resp.headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(mime));
    Ok(resp)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DisposeBody {
    disposition: String,
    by: String,
    #[serde(default)]
    reason: Option<String>,
}

async fn dispose(
    State(app): State<Arc<App>>,
    UrlPath(id): UrlPath<String>,
    b: Bytes,
) -> ApiResult<Response> {
    check_id(&id)?;
    let d: DisposeBody = body("POST /api/inspections/{id}/disposition", &b)?;
    let disposition = Disposition::parse(d.disposition.trim()).ok_or_else(|| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            format!(
                "disposition {:?}: expected accepted, rejected, re-thread or recheck",
                d.disposition
            ),
        )
    })?;
    let by = d.by.trim().to_string();
    if by.is_empty() || by.len() > 120 || by.chars().any(char::is_control) {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "by: the operator's name is required (at most 120 characters)",
        ));
    }
    let s = app.session.clone();
    let rec = blocking(move || {
        let db = s.db()?.to_path_buf();
        Ok(inspect::dispose(
            &db,
            &id,
            disposition,
            &by,
            d.reason.filter(|r| !r.trim().is_empty()),
        )?)
    })
    .await?;
    Ok((StatusCode::CREATED, Json(rec)).into_response())
}

async fn spc(
    State(app): State<Arc<App>>,
    UrlPath(element): UrlPath<String>,
    Query(q): Query<HashMap<String, String>>,
) -> ApiResult<Response> {
    let last = match q.get("last") {
        None => None,
        Some(v) => Some(v.parse::<usize>().ok().filter(|n| *n >= 2).ok_or_else(|| {
            ApiError::new(
                StatusCode::BAD_REQUEST,
                format!("last={v:?}: expected a count of at least 2"),
            )
        })?),
    };
    let units = match q.get("units").map(String::as_str) {
        None | Some("mm") => crate::app::config::Units::Mm,
        Some("inch") => crate::app::config::Units::Inch,
        Some(v) => {
            return Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                format!("units={v:?}: expected \"mm\" or \"inch\""),
            ))
        }
    };
    let s = app.session.clone();
    let svg = blocking(move || s.spc_svg(&element, last, units)).await?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct VerificationBody {
    standard: String,
    certificate: String,
    result: String,
    by: String,
}

async fn add_verification(
    State(app): State<Arc<App>>,
    caller: Option<axum::Extension<Caller>>,
    b: Bytes,
) -> ApiResult<Response> {
    engineer_only(role_of(caller), "recording a verification")?;
    let v: VerificationBody = body("POST /api/verifications", &b)?;
    let pass = match v.result.as_str() {
        "pass" => true,
        "fail" => false,
        r => {
            return Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                format!("result {r:?}: expected pass or fail"),
            ))
        }
    };
    for (k, x) in [
        ("standard", &v.standard),
        ("certificate", &v.certificate),
        ("by", &v.by),
    ] {
        if x.trim().is_empty() {
            return Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                format!("{k}: empty"),
            ));
        }
    }
    let s = app.session.clone();
    let rec = blocking(move || {
        let db = s.db()?.to_path_buf();
        let rec = inspect::add_verification(
            &db,
            VerificationRecord {
                id: 0,
                rig: s.rig_name().to_string(),
                standard_serial: v.standard.trim().into(),
                certificate: v.certificate.trim().into(),
                pass,
                at: String::new(),
                by: Some(v.by.trim().into()),
            },
        )?;
        s.refresh_admission()?;
        Ok(rec)
    })
    .await?;
    Ok((StatusCode::CREATED, Json(rec)).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibrationBody {
    valid_days: f64,
    approved_by: String,
}

async fn add_calibration(
    State(app): State<Arc<App>>,
    caller: Option<axum::Extension<Caller>>,
    b: Bytes,
) -> ApiResult<Response> {
    engineer_only(role_of(caller), "registering a calibration")?;
    let c: CalibrationBody = body("POST /api/calibrations", &b)?;
    if c.approved_by.trim().is_empty() {
        return Err(ApiError::new(StatusCode::BAD_REQUEST, "approved_by: empty"));
    }
    let s = app.session.clone();
    let rec = blocking(move || {
        let db = s.db()?.to_path_buf();
        let rec = inspect::add_calibration(
            &db,
            s.calib_path(),
            s.rig_name(),
            c.valid_days,
            c.approved_by.trim(),
        )?;
        s.refresh_admission()?;
        Ok(rec)
    })
    .await?;
    Ok((StatusCode::CREATED, Json(rec)).into_response())
}
