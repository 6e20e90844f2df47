//! The wire protocol of hw/PROTOCOL.md: CRC-16/CCITT-FALSE, COBS framing with `0x00` delimiters,
//! a streaming frame decoder that resynchronises after garbage, and the typed messages.
//! Section numbers (§) refer to hw/PROTOCOL.md.

use thiserror::Error;

/// Protocol version spoken here (HELLO `proto`, §5): 2 adds the stepper axis (§11).
pub const PROTOCOL_VERSION: u8 = 2;
/// Oldest protocol version the host still talks to (a version-1 board has no axis).
pub const PROTOCOL_VERSION_MIN: u8 = 1;
/// Largest DATA length of a frame (§2).
pub const MAX_DATA_LEN: usize = 48;
/// Bytes collected without a delimiter after which a frame is bad (§3).
pub const MAX_COLLECT_LEN: usize = 64;
/// The frame delimiter (§2).
pub const DELIMITER: u8 = 0x00;
/// SEQ of unsolicited controller frames (§4).
pub const SEQ_UNSOLICITED: u8 = 0;
/// Flag added to a request TYPE to form its response TYPE (§4).
pub const RESPONSE_FLAG: u8 = 0x80;
/// TYPE of the EVENT frame (§6.2).
pub const TYPE_EVENT: u8 = 0xC0;
/// TYPE of the AXIS EVENT frame (§11.4, protocol 2).
pub const TYPE_AXIS_EVENT: u8 = 0xC1;

/// Request TYPE codes (§5).
pub mod kind {
    /// HELLO: firmware version, serial number, capabilities.
    pub const HELLO: u8 = 0x01;
    /// LASER: switch the laser on or off.
    pub const LASER: u8 = 0x02;
    /// POWER: drive level in permille.
    pub const POWER: u8 = 0x03;
    /// PULSE: one laser pulse of a given duration.
    pub const PULSE: u8 = 0x04;
    /// TRIGGER: laser strobe plus delayed camera trigger line.
    pub const TRIGGER: u8 = 0x05;
    /// STATUS: laser state, interlock, temperature, faults.
    pub const STATUS: u8 = 0x06;
    /// HEARTBEAT: feeds the watchdog.
    pub const HEARTBEAT: u8 = 0x07;
    /// AXIS STATUS: position, target, encoder, state, switches, fault (protocol 2).
    pub const AXIS_STATUS: u8 = 0x08;
    /// AXIS HOME: start the homing cycle (protocol 2).
    pub const AXIS_HOME: u8 = 0x09;
    /// AXIS MOVE: move to an absolute target in steps (protocol 2).
    pub const AXIS_MOVE: u8 = 0x0A;
    /// AXIS STOP: decelerate to a stop, position kept (protocol 2).
    pub const AXIS_STOP: u8 = 0x0B;
    /// AXIS CONFIG: set step size, soft limits, speeds, acceleration (protocol 2).
    pub const AXIS_CONFIG: u8 = 0x0C;
    /// AXIS CONFIG GET: read the configuration in force (protocol 2).
    pub const AXIS_CONFIG_GET: u8 = 0x0D;
}

/// Capability bits of HELLO `caps` (§5).
pub mod caps {
    /// Laser on/off.
    pub const LASER: u16 = 1 << 0;
    /// Power setting.
    pub const POWER: u16 = 1 << 1;
    /// Timed pulses.
    pub const PULSE: u16 = 1 << 2;
    /// Strobe plus camera trigger line.
    pub const TRIGGER: u16 = 1 << 3;
    /// Interlock input.
    pub const INTERLOCK: u16 = 1 << 4;
    /// Temperature sensor.
    pub const TEMPERATURE: u16 = 1 << 5;
    /// Every capability of protocol 1.
    pub const ALL: u16 = 0x003F;
    /// A step/dir stepper axis is fitted: the AXIS messages work (protocol 2).
    pub const AXIS: u16 = 1 << 6;
    /// The axis has a motor encoder: AXIS STATUS `encoder_steps` is live and checked (protocol 2).
    pub const ENCODER: u16 = 1 << 7;
}

/// Fault bits of STATUS/EVENT `faults` (§8).
pub mod faults {
    /// The interlock is open (live).
    pub const INTERLOCK_OPEN: u16 = 1 << 0;
    /// Diode over temperature (live, with hysteresis).
    pub const OVER_TEMPERATURE: u16 = 1 << 1;
    /// The watchdog switched the laser off (latched until a successful ON).
    pub const WATCHDOG_TRIPPED: u16 = 1 << 2;
    /// Laser diode fault (live).
    pub const DIODE_FAULT: u16 = 1 << 3;
}

/// Why a frame was bad (§3); bad frames are dropped without reply.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameError {
    /// More than [`MAX_COLLECT_LEN`] bytes without a delimiter.
    #[error("frame overflow: more than {MAX_COLLECT_LEN} bytes without a 0x00 delimiter")]
    Overflow,
    /// A COBS code byte points past the end of the frame.
    #[error("COBS decoding failed: code byte at offset {offset} points past the end")]
    Cobs {
        /// Offset of the offending code byte in the encoded frame.
        offset: usize,
    },
    /// The body is shorter than 5 bytes or LEN does not match.
    #[error("bad length: body of {body_len} bytes, LEN field says {len_field} data bytes")]
    Length {
        /// Decoded body length in bytes.
        body_len: usize,
        /// The LEN field (or 0 if the body was too short to hold it).
        len_field: usize,
    },
    /// CRC mismatch.
    #[error("CRC mismatch: frame says 0x{received:04X}, computed 0x{computed:04X}")]
    Crc {
        /// CRC carried by the frame.
        received: u16,
        /// CRC computed over the body.
        computed: u16,
    },
}

/// CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0) of `data` (§2).
pub fn crc16(data: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in data {
        crc ^= u16::from(b) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// COBS-encodes `data`, appending to `out` (no delimiters).
pub fn cobs_encode(data: &[u8], out: &mut Vec<u8>) {
    let mut code_pos = out.len();
    out.push(0);
    let mut code: u8 = 1;
    for &b in data {
        if b == 0 {
            out[code_pos] = code;
            code_pos = out.len();
            out.push(0);
            code = 1;
        } else {
            out.push(b);
            code += 1;
            if code == 0xFF {
                out[code_pos] = code;
                code_pos = out.len();
                out.push(0);
                code = 1;
            }
        }
    }
    out[code_pos] = code;
}

/// Decodes one COBS-encoded frame (without delimiters).
pub fn cobs_decode(encoded: &[u8]) -> Result<Vec<u8>, FrameError> {
    let mut out = Vec::with_capacity(encoded.len());
    let mut i = 0;
    while i < encoded.len() {
        let code = encoded[i] as usize;
        if code == 0 || i + code > encoded.len() {
            return Err(FrameError::Cobs { offset: i });
        }
        out.extend_from_slice(&encoded[i + 1..i + code]);
        i += code;
        if code < 0xFF && i < encoded.len() {
            out.push(0);
        }
    }
    Ok(out)
}

/// One frame: SEQ, TYPE and DATA (§2).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// Sequence number (§4).
    pub seq: u8,
    /// Message type (§5).
    pub kind: u8,
    /// Payload, at most [`MAX_DATA_LEN`] bytes.
    pub data: Vec<u8>,
}

impl Frame {
    /// A frame of the given SEQ, TYPE and DATA.
    pub fn new(seq: u8, kind: u8, data: Vec<u8>) -> Frame {
        Frame { seq, kind, data }
    }

    /// The body before COBS: SEQ, TYPE, LEN, DATA, CRC (low byte first).
    pub fn body(&self) -> Vec<u8> {
        debug_assert!(self.data.len() <= MAX_DATA_LEN);
        let mut body = Vec::with_capacity(self.data.len() + 5);
        body.push(self.seq);
        body.push(self.kind);
        body.push(self.data.len() as u8);
        body.extend_from_slice(&self.data);
        let crc = crc16(&body);
        body.extend_from_slice(&crc.to_le_bytes());
        body
    }

    /// The complete wire bytes: `0x00 COBS(body) 0x00`.
    pub fn encode(&self) -> Vec<u8> {
        let body = self.body();
        let mut out = Vec::with_capacity(body.len() + 4);
        out.push(DELIMITER);
        cobs_encode(&body, &mut out);
        out.push(DELIMITER);
        out
    }

    /// Parses a decoded body (after COBS), checking length and CRC (§3 steps 4-5).
    pub fn from_body(body: &[u8]) -> Result<Frame, FrameError> {
        if body.len() < 5 {
            return Err(FrameError::Length {
                body_len: body.len(),
                len_field: body.get(2).copied().unwrap_or(0) as usize,
            });
        }
        let len_field = body[2] as usize;
        if len_field != body.len() - 5 || len_field > MAX_DATA_LEN {
            return Err(FrameError::Length {
                body_len: body.len(),
                len_field,
            });
        }
        let split = body.len() - 2;
        let computed = crc16(&body[..split]);
        let received = u16::from_le_bytes([body[split], body[split + 1]]);
        if computed != received {
            return Err(FrameError::Crc { received, computed });
        }
        Ok(Frame {
            seq: body[0],
            kind: body[1],
            data: body[3..split].to_vec(),
        })
    }
}

/// Streaming receiver of §3: feed it bytes, it yields good frames and reports bad ones.
#[derive(Debug, Default)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    overflowed: bool,
}

impl FrameDecoder {
    /// An empty decoder.
    pub fn new() -> FrameDecoder {
        FrameDecoder::default()
    }

    /// Feeds one byte; returns a frame (or why it was bad) when a delimiter completes one.
    pub fn push(&mut self, byte: u8) -> Option<Result<Frame, FrameError>> {
        if byte != DELIMITER {
            if self.overflowed {
                return None;
            }
            if self.buf.len() >= MAX_COLLECT_LEN {
                self.buf.clear();
                self.overflowed = true;
                return Some(Err(FrameError::Overflow));
            }
            self.buf.push(byte);
            return None;
        }
        if self.overflowed {
            self.overflowed = false;
            return None;
        }
        if self.buf.is_empty() {
            return None;
        }
        let result = cobs_decode(&self.buf).and_then(|body| Frame::from_body(&body));
        self.buf.clear();
        Some(result)
    }

    /// Feeds many bytes; returns every completed frame or error, in order.
    pub fn feed(&mut self, bytes: &[u8]) -> Vec<Result<Frame, FrameError>> {
        bytes.iter().filter_map(|&b| self.push(b)).collect()
    }

    /// Forgets any partly collected frame (e.g. after reopening the port).
    pub fn reset(&mut self) {
        self.buf.clear();
        self.overflowed = false;
    }
}

/// STATUS codes of responses (§7).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StatusCode {
    /// Executed.
    Ok,
    /// TYPE unknown to the firmware.
    UnknownType,
    /// LEN wrong for TYPE.
    BadLength,
    /// A value out of range.
    BadArgument,
    /// Refused: the safety interlock is open.
    InterlockOpen,
    /// Refused: over-temperature or diode fault.
    Fault,
    /// Refused in the current state.
    BadState,
    /// Refused: the axis is not homed (protocol 2).
    NotHomed,
    /// Refused: the target is outside the soft limits (protocol 2).
    SoftLimit,
    /// Refused: no axis is fitted (protocol 2).
    NoAxis,
    /// A code this host does not know.
    Other(u8),
}

impl StatusCode {
    /// The wire code.
    pub fn code(self) -> u8 {
        match self {
            StatusCode::Ok => 0x00,
            StatusCode::UnknownType => 0x01,
            StatusCode::BadLength => 0x02,
            StatusCode::BadArgument => 0x03,
            StatusCode::InterlockOpen => 0x04,
            StatusCode::Fault => 0x05,
            StatusCode::BadState => 0x06,
            StatusCode::NotHomed => 0x07,
            StatusCode::SoftLimit => 0x08,
            StatusCode::NoAxis => 0x09,
            StatusCode::Other(c) => c,
        }
    }

    /// From the wire code.
    pub fn from_code(code: u8) -> StatusCode {
        match code {
            0x00 => StatusCode::Ok,
            0x01 => StatusCode::UnknownType,
            0x02 => StatusCode::BadLength,
            0x03 => StatusCode::BadArgument,
            0x04 => StatusCode::InterlockOpen,
            0x05 => StatusCode::Fault,
            0x06 => StatusCode::BadState,
            0x07 => StatusCode::NotHomed,
            0x08 => StatusCode::SoftLimit,
            0x09 => StatusCode::NoAxis,
            c => StatusCode::Other(c),
        }
    }
}

impl std::fmt::Display for StatusCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StatusCode::Ok => write!(f, "ok"),
            StatusCode::UnknownType => write!(f, "unknown message type"),
            StatusCode::BadLength => write!(f, "bad length"),
            StatusCode::BadArgument => write!(f, "argument out of range"),
            StatusCode::InterlockOpen => write!(f, "interlock open"),
            StatusCode::Fault => write!(f, "fault (over-temperature or diode fault)"),
            StatusCode::BadState => write!(f, "not allowed in the current state"),
            StatusCode::NotHomed => write!(f, "the axis is not homed (home it first)"),
            StatusCode::SoftLimit => write!(f, "target outside the soft limits"),
            StatusCode::NoAxis => write!(f, "no axis fitted"),
            StatusCode::Other(c) => write!(f, "unknown status code 0x{c:02X}"),
        }
    }
}

/// Why the laser last changed state (§8 reason codes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reason {
    /// Reset.
    Boot,
    /// A LASER command of the host.
    Command,
    /// No good request within the watchdog time.
    Watchdog,
    /// The interlock opened.
    Interlock,
    /// Over-temperature or diode fault.
    Fault,
    /// A PULSE started or ended.
    Pulse,
    /// A TRIGGER strobe started or ended.
    Trigger,
    /// A code this host does not know.
    Other(u8),
}

impl Reason {
    /// The wire code.
    pub fn code(self) -> u8 {
        match self {
            Reason::Boot => 0,
            Reason::Command => 1,
            Reason::Watchdog => 2,
            Reason::Interlock => 3,
            Reason::Fault => 4,
            Reason::Pulse => 5,
            Reason::Trigger => 6,
            Reason::Other(c) => c,
        }
    }

    /// From the wire code.
    pub fn from_code(code: u8) -> Reason {
        match code {
            0 => Reason::Boot,
            1 => Reason::Command,
            2 => Reason::Watchdog,
            3 => Reason::Interlock,
            4 => Reason::Fault,
            5 => Reason::Pulse,
            6 => Reason::Trigger,
            c => Reason::Other(c),
        }
    }

    /// Lower-case name used in JSON output (`"command"`, `"watchdog"`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Reason::Boot => "boot",
            Reason::Command => "command",
            Reason::Watchdog => "watchdog",
            Reason::Interlock => "interlock",
            Reason::Fault => "fault",
            Reason::Pulse => "pulse",
            Reason::Trigger => "trigger",
            Reason::Other(_) => "other",
        }
    }
}

/// A host request (§5).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// HELLO.
    Hello,
    /// LASER on (`true`) or off.
    Laser(bool),
    /// POWER in permille (0..=1000).
    Power(u16),
    /// PULSE of `duration_us`.
    Pulse {
        /// Pulse duration in microseconds.
        duration_us: u32,
    },
    /// TRIGGER: strobe of `strobe_us`, camera line `delay_us` after the strobe start.
    Trigger {
        /// Delay from strobe start to the camera trigger line, microseconds.
        delay_us: u32,
        /// Laser strobe duration in microseconds (0 = camera line only).
        strobe_us: u32,
    },
    /// STATUS.
    Status,
    /// HEARTBEAT.
    Heartbeat,
    /// AXIS STATUS.
    AxisStatus,
    /// AXIS HOME.
    AxisHome,
    /// AXIS MOVE to an absolute target, steps from home.
    AxisMove {
        /// Target position, steps from home.
        target_steps: i32,
    },
    /// AXIS STOP.
    AxisStop,
    /// AXIS CONFIG (set).
    AxisConfig(AxisConfig),
    /// AXIS CONFIG GET.
    AxisConfigGet,
}

impl Request {
    /// The request TYPE code.
    pub fn kind(&self) -> u8 {
        match self {
            Request::Hello => kind::HELLO,
            Request::Laser(_) => kind::LASER,
            Request::Power(_) => kind::POWER,
            Request::Pulse { .. } => kind::PULSE,
            Request::Trigger { .. } => kind::TRIGGER,
            Request::Status => kind::STATUS,
            Request::Heartbeat => kind::HEARTBEAT,
            Request::AxisStatus => kind::AXIS_STATUS,
            Request::AxisHome => kind::AXIS_HOME,
            Request::AxisMove { .. } => kind::AXIS_MOVE,
            Request::AxisStop => kind::AXIS_STOP,
            Request::AxisConfig(_) => kind::AXIS_CONFIG,
            Request::AxisConfigGet => kind::AXIS_CONFIG_GET,
        }
    }

    /// Upper-case command name for messages (`"LASER ON"`, `"PULSE"`, ...).
    pub fn name(&self) -> &'static str {
        match self {
            Request::Hello => "HELLO",
            Request::Laser(true) => "LASER ON",
            Request::Laser(false) => "LASER OFF",
            Request::Power(_) => "POWER",
            Request::Pulse { .. } => "PULSE",
            Request::Trigger { .. } => "TRIGGER",
            Request::Status => "STATUS",
            Request::Heartbeat => "HEARTBEAT",
            Request::AxisStatus => "AXIS STATUS",
            Request::AxisHome => "AXIS HOME",
            Request::AxisMove { .. } => "AXIS MOVE",
            Request::AxisStop => "AXIS STOP",
            Request::AxisConfig(_) => "AXIS CONFIG",
            Request::AxisConfigGet => "AXIS CONFIG GET",
        }
    }

    /// The request DATA.
    pub fn data(&self) -> Vec<u8> {
        match *self {
            Request::Hello
            | Request::Status
            | Request::Heartbeat
            | Request::AxisStatus
            | Request::AxisHome
            | Request::AxisStop
            | Request::AxisConfigGet => Vec::new(),
            Request::AxisMove { target_steps } => target_steps.to_le_bytes().to_vec(),
            Request::AxisConfig(c) => c.to_bytes().to_vec(),
            Request::Laser(on) => vec![u8::from(on)],
            Request::Power(p) => p.to_le_bytes().to_vec(),
            Request::Pulse { duration_us } => duration_us.to_le_bytes().to_vec(),
            Request::Trigger {
                delay_us,
                strobe_us,
            } => {
                let mut d = delay_us.to_le_bytes().to_vec();
                d.extend_from_slice(&strobe_us.to_le_bytes());
                d
            }
        }
    }

    /// The request as a frame with sequence number `seq`.
    pub fn to_frame(&self, seq: u8) -> Frame {
        Frame::new(seq, self.kind(), self.data())
    }

    /// Parses a request frame; the error is the STATUS the controller answers with.
    pub fn from_frame(frame: &Frame) -> Result<Request, StatusCode> {
        let d = &frame.data;
        let need = |n: usize| {
            if d.len() == n {
                Ok(())
            } else {
                Err(StatusCode::BadLength)
            }
        };
        match frame.kind {
            kind::HELLO => need(0).map(|_| Request::Hello),
            kind::LASER => {
                need(1)?;
                match d[0] {
                    0 => Ok(Request::Laser(false)),
                    1 => Ok(Request::Laser(true)),
                    _ => Err(StatusCode::BadArgument),
                }
            }
            kind::POWER => {
                need(2)?;
                Ok(Request::Power(u16::from_le_bytes([d[0], d[1]])))
            }
            kind::PULSE => {
                need(4)?;
                Ok(Request::Pulse {
                    duration_us: read_u32(d, 0),
                })
            }
            kind::TRIGGER => {
                need(8)?;
                Ok(Request::Trigger {
                    delay_us: read_u32(d, 0),
                    strobe_us: read_u32(d, 4),
                })
            }
            kind::STATUS => need(0).map(|_| Request::Status),
            kind::HEARTBEAT => need(0).map(|_| Request::Heartbeat),
            kind::AXIS_STATUS => need(0).map(|_| Request::AxisStatus),
            kind::AXIS_HOME => need(0).map(|_| Request::AxisHome),
            kind::AXIS_MOVE => {
                need(4)?;
                Ok(Request::AxisMove {
                    target_steps: read_u32(d, 0) as i32,
                })
            }
            kind::AXIS_STOP => need(0).map(|_| Request::AxisStop),
            kind::AXIS_CONFIG => {
                need(AxisConfig::LEN)?;
                Ok(Request::AxisConfig(AxisConfig::from_bytes(d)))
            }
            kind::AXIS_CONFIG_GET => need(0).map(|_| Request::AxisConfigGet),
            _ => Err(StatusCode::UnknownType),
        }
    }
}

fn read_u16(d: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([d[at], d[at + 1]])
}

fn read_u32(d: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([d[at], d[at + 1], d[at + 2], d[at + 3]])
}

/// A response field list shorter than the protocol requires.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{what} response has {got} data bytes, expected {expected}")]
pub struct ShortResponse {
    /// Which response.
    pub what: &'static str,
    /// DATA length received.
    pub got: usize,
    /// DATA length required.
    pub expected: &'static str,
}

/// HELLO response / banner fields (§5).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HelloInfo {
    /// Protocol version of the firmware.
    pub protocol: u8,
    /// Firmware version (major, minor, patch).
    pub firmware: (u8, u8, u8),
    /// Capability bits ([`caps`]).
    pub caps: u16,
    /// Watchdog time in milliseconds.
    pub watchdog_ms: u16,
    /// Board serial number.
    pub serial: String,
}

impl HelloInfo {
    /// DATA of a HELLO response (STATUS OK first).
    pub fn to_data(&self) -> Vec<u8> {
        let mut d = vec![
            StatusCode::Ok.code(),
            self.protocol,
            self.firmware.0,
            self.firmware.1,
            self.firmware.2,
        ];
        d.extend_from_slice(&self.caps.to_le_bytes());
        d.extend_from_slice(&self.watchdog_ms.to_le_bytes());
        d.extend_from_slice(&self.serial.as_bytes()[..self.serial.len().min(16)]);
        d
    }

    /// Parses DATA of a HELLO response (STATUS byte included).
    pub fn from_data(d: &[u8]) -> Result<HelloInfo, ShortResponse> {
        if d.len() < 10 {
            return Err(ShortResponse {
                what: "HELLO",
                got: d.len(),
                expected: "10..=25",
            });
        }
        Ok(HelloInfo {
            protocol: d[1],
            firmware: (d[2], d[3], d[4]),
            caps: read_u16(d, 5),
            watchdog_ms: read_u16(d, 7),
            serial: String::from_utf8_lossy(&d[9..]).into_owned(),
        })
    }

    /// Firmware version as `major.minor.patch`.
    pub fn firmware_string(&self) -> String {
        format!(
            "{}.{}.{}",
            self.firmware.0, self.firmware.1, self.firmware.2
        )
    }
}

/// STATUS response fields (§5).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StatusReport {
    /// Laser emitting.
    pub laser_on: bool,
    /// Interlock open.
    pub interlock_open: bool,
    /// Diode temperature in 0.01 °C.
    pub temperature_centi_c: i16,
    /// Fault bits ([`faults`]).
    pub faults: u16,
    /// Drive level in permille.
    pub power_permille: u16,
    /// Why the laser last changed state.
    pub last_reason: Reason,
    /// Bad frames received since reset.
    pub rx_bad: u16,
    /// Triggers fired since reset.
    pub trigger_count: u32,
    /// Milliseconds since reset (wrapping).
    pub uptime_ms: u32,
}

impl StatusReport {
    /// DATA of a STATUS response (STATUS OK first).
    pub fn to_data(&self) -> Vec<u8> {
        let mut d = vec![
            StatusCode::Ok.code(),
            u8::from(self.laser_on),
            u8::from(self.interlock_open),
        ];
        d.extend_from_slice(&self.temperature_centi_c.to_le_bytes());
        d.extend_from_slice(&self.faults.to_le_bytes());
        d.extend_from_slice(&self.power_permille.to_le_bytes());
        d.push(self.last_reason.code());
        d.extend_from_slice(&self.rx_bad.to_le_bytes());
        d.extend_from_slice(&self.trigger_count.to_le_bytes());
        d.extend_from_slice(&self.uptime_ms.to_le_bytes());
        d
    }

    /// Parses DATA of a STATUS response (STATUS byte included).
    pub fn from_data(d: &[u8]) -> Result<StatusReport, ShortResponse> {
        if d.len() != 20 {
            return Err(ShortResponse {
                what: "STATUS",
                got: d.len(),
                expected: "20",
            });
        }
        Ok(StatusReport {
            laser_on: d[1] != 0,
            interlock_open: d[2] != 0,
            temperature_centi_c: read_u16(d, 3) as i16,
            faults: read_u16(d, 5),
            power_permille: read_u16(d, 7),
            last_reason: Reason::from_code(d[9]),
            rx_bad: read_u16(d, 10),
            trigger_count: read_u32(d, 12),
            uptime_ms: read_u32(d, 16),
        })
    }

    /// Temperature in °C.
    pub fn temperature_c(&self) -> f64 {
        f64::from(self.temperature_centi_c) / 100.0
    }

    /// Names of the set fault bits.
    pub fn fault_names(&self) -> Vec<&'static str> {
        fault_names(self.faults)
    }
}

/// Names of the set bits of a `faults` word.
pub fn fault_names(bits: u16) -> Vec<&'static str> {
    let mut v = Vec::new();
    if bits & faults::INTERLOCK_OPEN != 0 {
        v.push("interlock_open");
    }
    if bits & faults::OVER_TEMPERATURE != 0 {
        v.push("over_temperature");
    }
    if bits & faults::WATCHDOG_TRIPPED != 0 {
        v.push("watchdog_tripped");
    }
    if bits & faults::DIODE_FAULT != 0 {
        v.push("diode_fault");
    }
    v
}

/// EVENT frame fields (§6.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Event {
    /// Laser state after the event.
    pub laser_on: bool,
    /// Why.
    pub reason: Reason,
    /// Fault bits.
    pub faults: u16,
}

impl Event {
    /// DATA of an EVENT frame.
    pub fn to_data(&self) -> Vec<u8> {
        let mut d = vec![u8::from(self.laser_on), self.reason.code()];
        d.extend_from_slice(&self.faults.to_le_bytes());
        d
    }

    /// Parses DATA of an EVENT frame.
    pub fn from_data(d: &[u8]) -> Result<Event, ShortResponse> {
        if d.len() != 4 {
            return Err(ShortResponse {
                what: "EVENT",
                got: d.len(),
                expected: "4",
            });
        }
        Ok(Event {
            laser_on: d[0] != 0,
            reason: Reason::from_code(d[1]),
            faults: read_u16(d, 2),
        })
    }
}

/// The axis configuration of AXIS CONFIG / AXIS CONFIG GET (§11.2), 24 bytes on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AxisConfig {
    /// Carriage travel per motor step, picometres (3 125 000 = 3.125 um).
    pub step_pm: u32,
    /// Lowest allowed MOVE target, steps from home.
    pub soft_min_steps: i32,
    /// Highest allowed MOVE target, steps from home.
    pub soft_max_steps: i32,
    /// Cruise speed of MOVE, steps/s.
    pub speed_sps: u32,
    /// Acceleration and deceleration, steps/s².
    pub accel_sps2: u32,
    /// Speed of the homing cycle, steps/s (at most `speed_sps`).
    pub home_speed_sps: u32,
}

impl AxisConfig {
    /// Bytes of the configuration on the wire.
    pub const LEN: usize = 24;

    /// The reset configuration of the reference axis: 5 mm lead screw, 200-step motor at 8
    /// microsteps (3.125 um a step), soft limits 0..300 mm, 20 mm/s, 100 mm/s², homing at 5 mm/s.
    pub fn reference() -> AxisConfig {
        AxisConfig {
            step_pm: 3_125_000,
            soft_min_steps: 0,
            soft_max_steps: 96_000,
            speed_sps: 6_400,
            accel_sps2: 32_000,
            home_speed_sps: 1_600,
        }
    }

    /// Travel per step, mm.
    pub fn mm_per_step(&self) -> f64 {
        f64::from(self.step_pm) * 1e-9
    }

    /// Why the board refuses this configuration (BAD_ARGUMENT), if it does; `max_rate_sps` is the
    /// fastest step rate the board can make.
    pub fn check(&self, max_rate_sps: u32) -> Result<(), &'static str> {
        if self.step_pm == 0 {
            return Err("step_pm must be above 0");
        }
        if self.soft_min_steps >= self.soft_max_steps {
            return Err("soft_min_steps must be below soft_max_steps");
        }
        if self.speed_sps == 0 || self.speed_sps > max_rate_sps {
            return Err("speed_sps must be 1..=the board's maximum step rate");
        }
        if self.accel_sps2 == 0 {
            return Err("accel_sps2 must be above 0");
        }
        if self.home_speed_sps == 0 || self.home_speed_sps > self.speed_sps {
            return Err("home_speed_sps must be 1..=speed_sps");
        }
        Ok(())
    }

    /// The 24 wire bytes.
    pub fn to_bytes(&self) -> [u8; 24] {
        let mut b = [0u8; 24];
        b[0..4].copy_from_slice(&self.step_pm.to_le_bytes());
        b[4..8].copy_from_slice(&self.soft_min_steps.to_le_bytes());
        b[8..12].copy_from_slice(&self.soft_max_steps.to_le_bytes());
        b[12..16].copy_from_slice(&self.speed_sps.to_le_bytes());
        b[16..20].copy_from_slice(&self.accel_sps2.to_le_bytes());
        b[20..24].copy_from_slice(&self.home_speed_sps.to_le_bytes());
        b
    }

    /// From 24 wire bytes (the caller checks the length).
    pub fn from_bytes(d: &[u8]) -> AxisConfig {
        AxisConfig {
            step_pm: read_u32(d, 0),
            soft_min_steps: read_u32(d, 4) as i32,
            soft_max_steps: read_u32(d, 8) as i32,
            speed_sps: read_u32(d, 12),
            accel_sps2: read_u32(d, 16),
            home_speed_sps: read_u32(d, 20),
        }
    }

    /// DATA of an AXIS CONFIG / AXIS CONFIG GET response (STATUS OK first).
    pub fn to_response(&self) -> Vec<u8> {
        let mut d = vec![StatusCode::Ok.code()];
        d.extend_from_slice(&self.to_bytes());
        d
    }

    /// Parses DATA of an AXIS CONFIG / AXIS CONFIG GET response (STATUS byte included).
    pub fn from_response(d: &[u8]) -> Result<AxisConfig, ShortResponse> {
        if d.len() != 1 + Self::LEN {
            return Err(ShortResponse {
                what: "AXIS CONFIG",
                got: d.len(),
                expected: "25",
            });
        }
        Ok(AxisConfig::from_bytes(&d[1..]))
    }
}

/// What the axis is doing (AXIS STATUS `state`, §11.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AxisMode {
    /// Standing, position unknown (after reset, a hard limit, an abrupt stop).
    NotHomed,
    /// Homed and standing.
    Idle,
    /// Homing cycle under way.
    Homing,
    /// Moving to the target.
    Moving,
    /// Decelerating after AXIS STOP.
    Stopping,
    /// A code this host does not know.
    Other(u8),
}

impl AxisMode {
    /// The wire code.
    pub fn code(self) -> u8 {
        match self {
            AxisMode::NotHomed => 0,
            AxisMode::Idle => 1,
            AxisMode::Homing => 2,
            AxisMode::Moving => 3,
            AxisMode::Stopping => 4,
            AxisMode::Other(c) => c,
        }
    }

    /// From the wire code.
    pub fn from_code(c: u8) -> AxisMode {
        match c {
            0 => AxisMode::NotHomed,
            1 => AxisMode::Idle,
            2 => AxisMode::Homing,
            3 => AxisMode::Moving,
            4 => AxisMode::Stopping,
            c => AxisMode::Other(c),
        }
    }
}

/// Why the axis last stopped abnormally (AXIS STATUS `fault`, AXIS EVENT, §11.3); latched until
/// the next successful homing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AxisFault {
    /// None since the last homing.
    None,
    /// The low (home-side) hard limit switch closed during a move.
    LimitLow,
    /// The high hard limit switch closed during a move.
    LimitHigh,
    /// The interlock opened while the axis moved.
    Interlock,
    /// No good request for watchdog_ms while the axis moved.
    Watchdog,
    /// The encoder disagreed with the step count by more than the tolerance (missed steps).
    PositionMismatch,
    /// The homing cycle did not find the home switch (or hit a limit).
    HomeFailed,
    /// A code this host does not know.
    Other(u8),
}

impl AxisFault {
    /// The wire code.
    pub fn code(self) -> u8 {
        match self {
            AxisFault::None => 0,
            AxisFault::LimitLow => 1,
            AxisFault::LimitHigh => 2,
            AxisFault::Interlock => 3,
            AxisFault::Watchdog => 4,
            AxisFault::PositionMismatch => 5,
            AxisFault::HomeFailed => 6,
            AxisFault::Other(c) => c,
        }
    }

    /// From the wire code.
    pub fn from_code(c: u8) -> AxisFault {
        match c {
            0 => AxisFault::None,
            1 => AxisFault::LimitLow,
            2 => AxisFault::LimitHigh,
            3 => AxisFault::Interlock,
            4 => AxisFault::Watchdog,
            5 => AxisFault::PositionMismatch,
            6 => AxisFault::HomeFailed,
            c => AxisFault::Other(c),
        }
    }

    /// Lower-case name (`"limit_high"`, `"watchdog"`, ...).
    pub fn name(self) -> &'static str {
        match self {
            AxisFault::None => "none",
            AxisFault::LimitLow => "limit_low",
            AxisFault::LimitHigh => "limit_high",
            AxisFault::Interlock => "interlock",
            AxisFault::Watchdog => "watchdog",
            AxisFault::PositionMismatch => "position_mismatch",
            AxisFault::HomeFailed => "home_failed",
            AxisFault::Other(_) => "other",
        }
    }
}

/// AXIS STATUS `flags` bits (§11.3).
pub mod axis_flags {
    /// The position is known (homed since the last abrupt stop).
    pub const HOMED: u8 = 1 << 0;
    /// The home switch is closed.
    pub const HOME_SWITCH: u8 = 1 << 1;
    /// The low hard limit switch is closed.
    pub const LIMIT_LOW: u8 = 1 << 2;
    /// The high hard limit switch is closed.
    pub const LIMIT_HIGH: u8 = 1 << 3;
}

/// AXIS STATUS response fields (§11.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AxisReport {
    /// What the axis is doing.
    pub mode: AxisMode,
    /// Flag bits ([`axis_flags`]).
    pub flags: u8,
    /// Why it last stopped abnormally.
    pub fault: AxisFault,
    /// Step counter, steps from home (meaningless unless HOMED).
    pub position_steps: i32,
    /// The target of the move under way or last made, steps.
    pub target_steps: i32,
    /// Encoder count in steps from home (equal to the position without an encoder).
    pub encoder_steps: i32,
}

impl AxisReport {
    /// Bytes of an AXIS STATUS response DATA, STATUS included.
    pub const LEN: usize = 16;

    /// Whether the position is known.
    pub fn homed(&self) -> bool {
        self.flags & axis_flags::HOMED != 0
    }

    /// DATA of an AXIS STATUS response (STATUS OK first).
    pub fn to_data(&self) -> Vec<u8> {
        let mut d = vec![
            StatusCode::Ok.code(),
            self.mode.code(),
            self.flags,
            self.fault.code(),
        ];
        d.extend_from_slice(&self.position_steps.to_le_bytes());
        d.extend_from_slice(&self.target_steps.to_le_bytes());
        d.extend_from_slice(&self.encoder_steps.to_le_bytes());
        d
    }

    /// Parses DATA of an AXIS STATUS response (STATUS byte included).
    pub fn from_data(d: &[u8]) -> Result<AxisReport, ShortResponse> {
        if d.len() != Self::LEN {
            return Err(ShortResponse {
                what: "AXIS STATUS",
                got: d.len(),
                expected: "16",
            });
        }
        Ok(AxisReport {
            mode: AxisMode::from_code(d[1]),
            flags: d[2],
            fault: AxisFault::from_code(d[3]),
            position_steps: read_u32(d, 4) as i32,
            target_steps: read_u32(d, 8) as i32,
            encoder_steps: read_u32(d, 12) as i32,
        })
    }
}

/// AXIS EVENT frame fields (§11.4): the axis stopped abnormally.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AxisEvent {
    /// Why.
    pub fault: AxisFault,
    /// The step counter where it stopped, steps.
    pub position_steps: i32,
}

impl AxisEvent {
    /// DATA of an AXIS EVENT frame.
    pub fn to_data(&self) -> Vec<u8> {
        let mut d = vec![self.fault.code()];
        d.extend_from_slice(&self.position_steps.to_le_bytes());
        d
    }

    /// Parses DATA of an AXIS EVENT frame.
    pub fn from_data(d: &[u8]) -> Result<AxisEvent, ShortResponse> {
        if d.len() != 5 {
            return Err(ShortResponse {
                what: "AXIS EVENT",
                got: d.len(),
                expected: "5",
            });
        }
        Ok(AxisEvent {
            fault: AxisFault::from_code(d[0]),
            position_steps: read_u32(d, 1) as i32,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cobs_round_trips_long_and_zero_heavy_bodies() {
        let cases: Vec<Vec<u8>> = vec![
            vec![],
            vec![0],
            vec![0, 0, 0],
            (1..=255u8).collect(),
            (0..600).map(|i| (i % 7) as u8).collect(),
        ];
        for c in cases {
            let mut enc = Vec::new();
            cobs_encode(&c, &mut enc);
            assert!(!enc.contains(&0), "encoded {c:?} contains a zero");
            assert_eq!(cobs_decode(&enc).unwrap(), c);
        }
    }

    #[test]
    fn every_request_round_trips_through_a_frame() {
        let reqs = [
            Request::Hello,
            Request::Laser(true),
            Request::Laser(false),
            Request::Power(1000),
            Request::Pulse { duration_us: 7 },
            Request::Trigger {
                delay_us: 0,
                strobe_us: 1_000_000,
            },
            Request::Status,
            Request::Heartbeat,
            Request::AxisStatus,
            Request::AxisHome,
            Request::AxisMove { target_steps: -7 },
            Request::AxisStop,
            Request::AxisConfig(AxisConfig::reference()),
            Request::AxisConfigGet,
        ];
        let mut dec = FrameDecoder::new();
        for (i, r) in reqs.iter().enumerate() {
            let f = r.to_frame(i as u8 + 1);
            let got = dec.feed(&f.encode());
            assert_eq!(got.len(), 1);
            let back = got[0].as_ref().unwrap();
            assert_eq!(back, &f);
            assert_eq!(Request::from_frame(back).unwrap(), *r);
        }
    }

    #[test]
    fn overflow_is_reported_once_and_decoder_recovers() {
        let mut dec = FrameDecoder::new();
        let garbage = vec![0x55u8; 200];
        let errs = dec.feed(&garbage);
        assert_eq!(errs, vec![Err(FrameError::Overflow)]);
        let f = Request::Status.to_frame(9);
        let got = dec.feed(&f.encode());
        assert_eq!(got, vec![Ok(f)]);
    }
}
