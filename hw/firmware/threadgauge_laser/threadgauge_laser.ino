// threadgauge laser/trigger controller firmware, protocol version 2 (hw/PROTOCOL.md): the laser,
// the camera trigger and the stepper axis of section 11.
//
// *** UNTESTED ON HARDWARE. *** Written from hw/PROTOCOL.md for an Arduino Uno/Nano class board
// (ATmega328P, 16 MHz). It has been checked only for syntax against a stub Arduino.h on the
// development machine; it has never run on a board or driven a laser. Review the pin map and the
// laser driver's enable polarity before connecting a laser. The emulator
// (src/driver/laser/emulator.rs) is the reference implementation that the host is tested against.
//
// Timing is done in loop() with micros(): pulse/strobe lengths and the camera-line delay have the
// jitter of one loop pass (tens of us). Use a hardware timer if the camera needs better.
// The axis makes at most one step per loop pass (AX_MAX_RATE steps/s); its trapezoid is computed
// per step in float (v^2 changes by 2a each step). A timer interrupt would step faster and
// smoother; this is the reference for the logic, not for the top speed.

#include <Arduino.h>
#include <math.h>
#include <string.h>

// ---- pin map (edit for your board) ----------------------------------------------------------
static const uint8_t PIN_LASER = 9;         // laser driver enable/PWM, HIGH = emitting
static const uint8_t PIN_CAMERA = 8;        // camera trigger line, HIGH pulse of 100 us
static const uint8_t PIN_INTERLOCK = 2;     // interlock loop to GND: LOW = closed, HIGH = open
static const uint8_t PIN_DIODE_FAULT = 3;   // driver fault output, LOW = fault
static const uint8_t PIN_TEMP = A0;         // TMP36 on the diode mount: 10 mV/degC, 500 mV at 0 degC
static const uint8_t PIN_STEP = 4;          // stepper driver STEP, a HIGH pulse per step
static const uint8_t PIN_DIR = 5;           // stepper driver DIR, HIGH = + (away from home)
static const uint8_t PIN_HOME = 7;          // home switch to GND: LOW = closed
static const uint8_t PIN_LIMIT_LOW = 10;    // low hard limit to GND (NC switches wired as LOW = ok
static const uint8_t PIN_LIMIT_HIGH = 11;   //   would be safer; here LOW = closed = hit)
static const uint8_t PIN_ENC_A = 12;        // motor encoder channel A (one count per step)
static const uint8_t PIN_ENC_B = 13;        // motor encoder channel B

// ---- protocol constants (hw/PROTOCOL.md) ----------------------------------------------------
static const uint8_t PROTO = 2, FW_MAJOR = 1, FW_MINOR = 1, FW_PATCH = 0;
static const uint16_t CAPS = 0x00FF;  // protocol-1 set, AXIS (bit 6), ENCODER (bit 7)
static const uint16_t WATCHDOG_MS = 500;
static const char SERIAL_NO[] = "TG-0001";
static const uint8_t MAX_DATA = 48, MAX_COLLECT = 64;
enum : uint8_t { T_HELLO = 1, T_LASER, T_POWER, T_PULSE, T_TRIGGER, T_STATUS, T_HEARTBEAT,
                 T_AXIS_STATUS, T_AXIS_HOME, T_AXIS_MOVE, T_AXIS_STOP, T_AXIS_CONFIG, T_AXIS_CONFIG_GET,
                 T_EVENT = 0xC0, T_AXIS_EVENT = 0xC1 };
enum : uint8_t { S_OK = 0, S_UNKNOWN_TYPE, S_BAD_LENGTH, S_BAD_ARGUMENT, S_INTERLOCK_OPEN, S_FAULT, S_BAD_STATE,
                 S_NOT_HOMED, S_SOFT_LIMIT, S_NO_AXIS };
enum : uint8_t { A_NOT_HOMED = 0, A_IDLE, A_HOMING, A_MOVING, A_STOPPING };
enum : uint8_t { AF_NONE = 0, AF_LIMIT_LOW, AF_LIMIT_HIGH, AF_INTERLOCK, AF_WATCHDOG, AF_MISMATCH, AF_HOME_FAILED };
enum : uint8_t { HP_NONE = 0, HP_RELEASE, HP_SEEK, HP_RETURN };
static const uint32_t AX_MAX_RATE = 8000;   // steps/s: one step per loop pass at most
static const int32_t ENC_TOLERANCE = 8;     // steps (section 11.5)
enum : uint8_t { R_BOOT = 0, R_COMMAND, R_WATCHDOG, R_INTERLOCK, R_FAULT, R_PULSE, R_TRIGGER };
enum : uint16_t { F_INTERLOCK = 1, F_OVER_TEMP = 2, F_WATCHDOG = 4, F_DIODE = 8 };

// ---- state -----------------------------------------------------------------------------------
static bool laser = false, continuous = false, timedActive = false;
static uint32_t timedStartUs = 0, timedLenUs = 0;
static uint8_t timedReason = R_PULSE;
static bool cameraPending = false, cameraHigh = false;
static uint32_t cameraAtUs = 0, cameraHighAtUs = 0;
static uint16_t powerPermille = 1000;
static bool interlockOpen = false, overTemp = false, diodeFault = false, wdTripped = false;
static uint8_t lastReason = R_BOOT;
static uint16_t rxBad = 0;
static uint32_t triggerCount = 0, lastRxMs = 0;
static int16_t tempCenti = 0;

static bool memoValid = false;
static uint8_t memoReq[3 + MAX_DATA];  // SEQ TYPE LEN DATA of the remembered request
static uint8_t memoResp[3 + MAX_DATA]; // SEQ TYPE LEN DATA of its response

// axis (section 11)
static uint32_t axStepPm = 3125000UL, axSpeed = 6400, axAccel = 32000, axHomeSpeed = 1600;
static int32_t axSoftMin = 0, axSoftMax = 96000;
static int32_t axPos = 0, axTarget = 0, axReported = 0, encCount = 0;
static bool axHomed = false, axRunning = false;
static int8_t axDir = 1;
static float axV = 0, axCap = 1;
static uint32_t axLastStepUs = 0;
static uint8_t axMode = A_NOT_HOMED, axFault = AF_NONE, axPhase = HP_NONE, encPrev = 0;
static bool swHome = false, swLow = false, swHigh = false;

static uint8_t rx[MAX_COLLECT];
static uint8_t rxLen = 0;
static bool rxOverflow = false;

// ---- CRC-16/CCITT-FALSE and COBS -------------------------------------------------------------
static uint16_t crc16(const uint8_t *d, uint8_t n) {
  uint16_t crc = 0xFFFF;
  for (uint8_t i = 0; i < n; i++) {
    crc ^= (uint16_t)d[i] << 8;
    for (uint8_t b = 0; b < 8; b++) crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
  }
  return crc;
}

static uint8_t cobsEncode(const uint8_t *in, uint8_t n, uint8_t *out) {
  uint8_t codePos = 0, o = 1, code = 1;
  for (uint8_t i = 0; i < n; i++) {
    if (in[i] == 0) {
      out[codePos] = code; codePos = o++; code = 1;
    } else {
      out[o++] = in[i]; code++;
      if (code == 0xFF) { out[codePos] = code; codePos = o++; code = 1; }
    }
  }
  out[codePos] = code;
  return o;
}

// Returns the decoded length, or -1 if a code byte points past the end (section 3).
static int cobsDecode(const uint8_t *in, uint8_t n, uint8_t *out) {
  uint8_t i = 0, o = 0;
  while (i < n) {
    uint8_t code = in[i];
    if (code == 0 || (uint16_t)i + code > n) return -1;
    for (uint8_t k = 1; k < code; k++) out[o++] = in[i + k];
    i += code;
    if (code < 0xFF && i < n) out[o++] = 0;
  }
  return o;
}

static void sendFrame(uint8_t seq, uint8_t type, const uint8_t *data, uint8_t len) {
  uint8_t body[5 + MAX_DATA], enc[8 + MAX_DATA];
  body[0] = seq; body[1] = type; body[2] = len;
  memcpy(body + 3, data, len);
  uint16_t crc = crc16(body, 3 + len);
  body[3 + len] = crc & 0xFF; body[4 + len] = crc >> 8;  // low byte first
  uint8_t n = cobsEncode(body, 5 + len, enc);
  Serial.write((uint8_t)0); Serial.write(enc, n); Serial.write((uint8_t)0);
}

// ---- outputs ---------------------------------------------------------------------------------
static void driveLaser(bool on) {
  if (on) analogWrite(PIN_LASER, (uint8_t)((uint32_t)powerPermille * 255 / 1000));
  else { analogWrite(PIN_LASER, 0); digitalWrite(PIN_LASER, LOW); }
}

static void setLaser(bool on, uint8_t reason) {
  laser = on; lastReason = reason; driveLaser(on);
}

static uint16_t faults() {
  return (interlockOpen ? F_INTERLOCK : 0) | (overTemp ? F_OVER_TEMP : 0) | (wdTripped ? F_WATCHDOG : 0) | (diodeFault ? F_DIODE : 0);
}

static void safetyOff(uint8_t reason) {
  bool was = laser;
  continuous = false; timedActive = false;
  if (!was) return;
  setLaser(false, reason);
  uint16_t f = faults();
  uint8_t ev[4] = {0, reason, (uint8_t)(f & 0xFF), (uint8_t)(f >> 8)};
  sendFrame(0, T_EVENT, ev, 4);
}

static uint8_t helloData(uint8_t *d) {
  uint8_t n = 0;
  d[n++] = S_OK; d[n++] = PROTO; d[n++] = FW_MAJOR; d[n++] = FW_MINOR; d[n++] = FW_PATCH;
  d[n++] = CAPS & 0xFF; d[n++] = CAPS >> 8; d[n++] = WATCHDOG_MS & 0xFF; d[n++] = WATCHDOG_MS >> 8;
  for (uint8_t i = 0; SERIAL_NO[i] && i < 16; i++) d[n++] = (uint8_t)SERIAL_NO[i];
  return n;
}

static uint32_t rd32(const uint8_t *d) { return (uint32_t)d[0] | ((uint32_t)d[1] << 8) | ((uint32_t)d[2] << 16) | ((uint32_t)d[3] << 24); }
static void wr32(uint8_t *d, uint32_t v) { d[0] = v; d[1] = v >> 8; d[2] = v >> 16; d[3] = v >> 24; }

static uint8_t refusal() {
  if (interlockOpen) return S_INTERLOCK_OPEN;
  if (overTemp || diodeFault) return S_FAULT;
  return S_OK;
}


// ---- axis ------------------------------------------------------------------------------------
static void wri32(uint8_t *d, int32_t v) { wr32(d, (uint32_t)v); }
static int32_t rdi32(const uint8_t *d) { return (int32_t)rd32(d); }
static bool axBusy() { return axMode == A_HOMING || axMode == A_MOVING || axMode == A_STOPPING; }

static void axGo(int32_t target, uint32_t speed) {
  axTarget = target; axCap = (float)speed;
  if (!axRunning) { axRunning = true; axV = 0; axLastStepUs = micros(); }
}

// Abrupt stop (the pulses stop at once): the position is lost, an AXIS EVENT goes out.
static void axFaultStop(uint8_t fault) {
  if (!axRunning && !axBusy() && fault != AF_MISMATCH) return;
  axRunning = false; axV = 0; axHomed = false; axPhase = HP_NONE; axMode = A_NOT_HOMED; axFault = fault;
  uint8_t ev[5]; ev[0] = fault; wri32(ev + 1, axPos);
  sendFrame(0, T_AXIS_EVENT, ev, 5);
}

static int32_t axSpan() { return (int32_t)(((int64_t)axSoftMax - axSoftMin) * 3 / 2 + 1000); }

static void axStartSeek() { axPhase = HP_SEEK; axGo(axPos - axSpan(), axHomeSpeed); }

static uint8_t axHome() {
  if (interlockOpen) return S_INTERLOCK_OPEN;
  if (axMode == A_HOMING) return S_OK;  // a retry: the cycle goes on
  if (axBusy()) return S_BAD_STATE;
  axHomed = false; axMode = A_HOMING;
  if (swHome || swLow) { axPhase = HP_RELEASE; axGo(axPos + axSpan(), axHomeSpeed); }
  else axStartSeek();
  return S_OK;
}

static uint8_t axMove(int32_t t) {
  if (axMode == A_HOMING) return S_BAD_STATE;
  if (interlockOpen) return S_INTERLOCK_OPEN;
  if (!axHomed) return S_NOT_HOMED;
  if (t < axSoftMin || t > axSoftMax) return S_SOFT_LIMIT;
  axReported = t; axMode = A_MOVING; axGo(t, axSpeed);
  return S_OK;
}

static void axStop() {
  if (axMode == A_HOMING) { axHomed = false; axPhase = HP_NONE; }
  if (axBusy() && axRunning) {
    // Stand where the braking ends: v^2 / 2a steps further on.
    int32_t stop = (int32_t)(axV * axV / (2.0f * (float)axAccel)) + 1;
    axTarget = axPos + axDir * stop; axMode = A_STOPPING;
  } else if (axBusy()) axMode = axHomed ? A_IDLE : A_NOT_HOMED;
}

static uint8_t axConfigData(uint8_t *r) {
  r[0] = S_OK; wr32(r + 1, axStepPm); wri32(r + 5, axSoftMin); wri32(r + 9, axSoftMax);
  wr32(r + 13, axSpeed); wr32(r + 17, axAccel); wr32(r + 21, axHomeSpeed);
  return 25;
}

static uint8_t axConfigure(const uint8_t *d) {
  if (axBusy()) return S_BAD_STATE;
  uint32_t pm = rd32(d), sp = rd32(d + 12), ac = rd32(d + 16), hs = rd32(d + 20);
  int32_t lo = rdi32(d + 4), hi = rdi32(d + 8);
  if (pm == 0 || lo >= hi || sp == 0 || sp > AX_MAX_RATE || ac == 0 || hs == 0 || hs > sp) return S_BAD_ARGUMENT;
  axStepPm = pm; axSoftMin = lo; axSoftMax = hi; axSpeed = sp; axAccel = ac; axHomeSpeed = hs;
  return S_OK;
}

static uint8_t axStatusData(uint8_t *r) {
  r[0] = S_OK; r[1] = axMode;
  r[2] = (axHomed ? 1 : 0) | (swHome ? 2 : 0) | (swLow ? 4 : 0) | (swHigh ? 8 : 0);
  r[3] = axFault;
  wri32(r + 4, axPos); wri32(r + 8, axReported); wri32(r + 12, encCount);
  return 16;
}

// One step when it is due; the velocity follows the trapezoid (v^2 +- 2a per step).
static void axStepper(uint32_t now) {
  if (!axRunning) return;
  float a2 = 2.0f * (float)axAccel;
  float vmin = (float)sqrt(a2);
  if (vmin > axCap) vmin = axCap;
  int32_t d = axTarget - axPos;
  if (d == 0 && axV <= vmin * 1.01f) { axRunning = false; axV = 0; return; }
  float v = axV < vmin ? vmin : axV;
  if ((uint32_t)(now - axLastStepUs) < (uint32_t)(1e6f / v)) return;
  int8_t want = d > 0 ? 1 : (d < 0 ? -1 : axDir);
  if (axV <= vmin * 1.01f) axDir = want;
  int32_t left = d * axDir;  // steps still to go in the present direction (<= 0: past it)
  float stop = axV * axV / a2;
  if (want != axDir || stop >= (float)left) {
    float v2 = axV * axV - a2; axV = v2 > vmin * vmin ? (float)sqrt(v2) : vmin;
  } else {
    float v2 = axV * axV + a2; axV = (float)sqrt(v2); if (axV > axCap) axV = axCap;
  }
  digitalWrite(PIN_DIR, axDir > 0 ? HIGH : LOW);
  digitalWrite(PIN_STEP, HIGH); digitalWrite(PIN_STEP, LOW);
  axPos += axDir; axLastStepUs = now;
}

static void readEncoder() {
  static const int8_t idx[4] = {0, 3, 1, 2};  // Gray code AB -> phase: 00 0, 10 1, 11 2, 01 3
  uint8_t c = (uint8_t)((digitalRead(PIN_ENC_A) == HIGH ? 2 : 0) | (digitalRead(PIN_ENC_B) == HIGH ? 1 : 0));
  int8_t dphase = (int8_t)((idx[c] - idx[encPrev] + 4) & 3);
  if (dphase == 1) encCount++; else if (dphase == 3) encCount--;
  encPrev = c;
}

static void axLogic() {
  if (axHomed && (encCount - axPos > ENC_TOLERANCE || axPos - encCount > ENC_TOLERANCE)) { axFaultStop(AF_MISMATCH); return; }
  if (axMode == A_HOMING) {
    if (axPhase == HP_RELEASE) {
      if (swHigh) axFaultStop(AF_HOME_FAILED);
      else if (!swHome && !swLow) axStartSeek();
      else if (!axRunning) axFaultStop(AF_HOME_FAILED);
    } else if (axPhase == HP_SEEK) {
      if (swHome) {
        // This step is position 0; brake past it and come back.
        encCount -= axPos; axPos = 0; axPhase = HP_RETURN; axGo(0, axHomeSpeed);
      } else if (swLow || !axRunning) axFaultStop(AF_HOME_FAILED);
    } else if (!axRunning) {
      axPhase = HP_NONE; axHomed = true; axFault = AF_NONE; axReported = 0; axMode = A_IDLE;
    }
  } else if (axMode == A_MOVING || axMode == A_STOPPING) {
    if (swLow) axFaultStop(AF_LIMIT_LOW);
    else if (swHigh) axFaultStop(AF_LIMIT_HIGH);
    else if (!axRunning) axMode = axHomed ? A_IDLE : A_NOT_HOMED;
  }
}

// Executes one request; writes response DATA into r and returns its length.
static uint8_t execute(uint8_t type, const uint8_t *d, uint8_t len, uint8_t *r) {
  static const uint8_t need[14] = {0, 0, 1, 2, 4, 8, 0, 0, 0, 0, 4, 0, 24, 0};
  if (type < T_HELLO || type > T_AXIS_CONFIG_GET) { r[0] = S_UNKNOWN_TYPE; return 1; }
  if (len != need[type]) { r[0] = S_BAD_LENGTH; if (type == T_LASER) { r[1] = laser; return 2; } return 1; }
  switch (type) {
    case T_HELLO: return helloData(r);
    case T_LASER:
      if (d[0] == 0) { continuous = false; timedActive = false; setLaser(false, R_COMMAND); r[0] = S_OK; r[1] = 0; return 2; }
      if (d[0] != 1) { r[0] = S_BAD_ARGUMENT; r[1] = laser; return 2; }
      r[0] = refusal();
      if (r[0] == S_OK) { continuous = true; timedActive = false; wdTripped = false; setLaser(true, R_COMMAND); }
      r[1] = laser; return 2;
    case T_POWER: {
      uint16_t p = d[0] | (d[1] << 8);
      if (p > 1000) { r[0] = S_BAD_ARGUMENT; return 1; }
      powerPermille = p; if (laser) driveLaser(true);
      r[0] = S_OK; r[1] = d[0]; r[2] = d[1]; return 3;
    }
    case T_PULSE: {
      uint32_t us = rd32(d);
      if (us == 0 || us > 1000000UL) { r[0] = S_BAD_ARGUMENT; return 1; }
      if (laser || timedActive) { r[0] = S_BAD_STATE; return 1; }
      if ((r[0] = refusal()) != S_OK) return 1;
      timedActive = true; timedStartUs = micros(); timedLenUs = us; timedReason = R_PULSE;
      setLaser(true, R_PULSE);
      return 1;
    }
    case T_TRIGGER: {
      uint32_t delayUs = rd32(d), strobeUs = rd32(d + 4);
      if (delayUs > 1000000UL || strobeUs > 1000000UL) { r[0] = S_BAD_ARGUMENT; return 1; }
      if (timedActive) { r[0] = S_BAD_STATE; return 1; }
      bool strobe = strobeUs > 0 && !continuous;
      if (strobe && (r[0] = refusal()) != S_OK) return 1;
      triggerCount++;
      uint32_t now = micros();
      if (strobe) { timedActive = true; timedStartUs = now; timedLenUs = strobeUs; timedReason = R_TRIGGER; setLaser(true, R_TRIGGER); }
      cameraPending = true; cameraAtUs = now + delayUs;
      r[0] = S_OK; wr32(r + 1, triggerCount); return 5;
    }
    case T_STATUS: {
      uint16_t f = faults();
      uint32_t up = millis();
      r[0] = S_OK; r[1] = laser; r[2] = interlockOpen;
      r[3] = tempCenti & 0xFF; r[4] = (uint16_t)tempCenti >> 8;
      r[5] = f & 0xFF; r[6] = f >> 8;
      r[7] = powerPermille & 0xFF; r[8] = powerPermille >> 8;
      r[9] = lastReason; r[10] = rxBad & 0xFF; r[11] = rxBad >> 8;
      wr32(r + 12, triggerCount); wr32(r + 16, up);
      return 20;
    }
    case T_HEARTBEAT:
      r[0] = S_OK; r[1] = laser; return 2;
    case T_AXIS_STATUS: return axStatusData(r);
    case T_AXIS_HOME: r[0] = axHome(); return 1;
    case T_AXIS_MOVE: {
      int32_t t = rdi32(d);
      r[0] = axMove(t);
      if (r[0] != S_OK) return 1;
      wri32(r + 1, t); return 5;
    }
    case T_AXIS_STOP: axStop(); r[0] = S_OK; return 1;
    case T_AXIS_CONFIG:
      if ((r[0] = axConfigure(d)) != S_OK) return 1;
      return axConfigData(r);
    default:  // T_AXIS_CONFIG_GET
      return axConfigData(r);
  }
}

static void handleBody(const uint8_t *b, uint8_t n) {
  if (n < 5 || b[2] != n - 5 || b[2] > MAX_DATA) { if (rxBad < 0xFFFF) rxBad++; return; }
  uint16_t crc = b[n - 2] | (b[n - 1] << 8);
  if (crc != crc16(b, n - 2)) { if (rxBad < 0xFFFF) rxBad++; return; }
  uint8_t seq = b[0], type = b[1], len = b[2];
  if (seq == 0 || (type & 0x80)) return;  // not a request (section 4)
  lastRxMs = millis();                    // any good request feeds the watchdog (section 8)
  // Section 4: only PULSE/TRIGGER are remembered; a retry is the identical next frame.
  if (memoValid && memcmp(memoReq, b, 3 + len) == 0) {
    sendFrame(memoResp[0], memoResp[1], memoResp + 3, memoResp[2]);
    return;
  }
  memoValid = false;
  uint8_t r[MAX_DATA];
  uint8_t rl = execute(type, b + 3, len, r);
  if (type == T_PULSE || type == T_TRIGGER) {
    memcpy(memoReq, b, 3 + len);
    memoResp[0] = seq; memoResp[1] = type | 0x80; memoResp[2] = rl; memcpy(memoResp + 3, r, rl);
    memoValid = true;
  }
  sendFrame(seq, type | 0x80, r, rl);
}

static void receiveByte(uint8_t c) {
  if (c != 0) {
    if (rxOverflow) return;
    if (rxLen >= MAX_COLLECT) { rxLen = 0; rxOverflow = true; if (rxBad < 0xFFFF) rxBad++; return; }
    rx[rxLen++] = c;
    return;
  }
  if (rxOverflow) { rxOverflow = false; return; }
  if (rxLen == 0) return;
  uint8_t body[MAX_COLLECT];
  int n = cobsDecode(rx, rxLen, body);
  rxLen = 0;
  if (n < 0) { if (rxBad < 0xFFFF) rxBad++; return; }
  handleBody(body, (uint8_t)n);
}

static void readInputs() {
  bool open = digitalRead(PIN_INTERLOCK) == HIGH;
  if (open != interlockOpen) { interlockOpen = open; if (open) safetyOff(R_INTERLOCK); }
  // TMP36: mV = raw * 5000 / 1024; degC = (mV - 500) / 10  ->  centi-degC = (mV - 500) * 10
  int32_t mv = (int32_t)analogRead(PIN_TEMP) * 5000 / 1024;
  tempCenti = (int16_t)((mv - 500) * 10);
  if (tempCenti >= 5500) overTemp = true; else if (tempCenti < 5000) overTemp = false;
  diodeFault = digitalRead(PIN_DIODE_FAULT) == LOW;
  if (overTemp || diodeFault) safetyOff(R_FAULT);
  swHome = digitalRead(PIN_HOME) == LOW;
  swLow = digitalRead(PIN_LIMIT_LOW) == LOW;
  swHigh = digitalRead(PIN_LIMIT_HIGH) == LOW;
  // Section 11.5: the axis does not move while the interlock is open.
  if (interlockOpen && (axRunning || axBusy())) axFaultStop(AF_INTERLOCK);
}

void setup() {
  pinMode(PIN_LASER, OUTPUT); digitalWrite(PIN_LASER, LOW);  // laser off before anything else
  pinMode(PIN_CAMERA, OUTPUT); digitalWrite(PIN_CAMERA, LOW);
  pinMode(PIN_INTERLOCK, INPUT_PULLUP);
  pinMode(PIN_DIODE_FAULT, INPUT_PULLUP);
  pinMode(PIN_STEP, OUTPUT); digitalWrite(PIN_STEP, LOW);
  pinMode(PIN_DIR, OUTPUT);
  pinMode(PIN_HOME, INPUT_PULLUP); pinMode(PIN_LIMIT_LOW, INPUT_PULLUP); pinMode(PIN_LIMIT_HIGH, INPUT_PULLUP);
  pinMode(PIN_ENC_A, INPUT_PULLUP); pinMode(PIN_ENC_B, INPUT_PULLUP);
  Serial.begin(115200);
  readInputs();
  lastRxMs = millis();
  uint8_t d[MAX_DATA];
  uint8_t n = helloData(d);
  sendFrame(0, T_HELLO | 0x80, d, n);  // banner (section 6.1)
}

void loop() {
  while (Serial.available() > 0) receiveByte((uint8_t)Serial.read());
  bool starved = (uint32_t)(millis() - lastRxMs) > WATCHDOG_MS;
  if (continuous && starved) { wdTripped = true; safetyOff(R_WATCHDOG); }
  // Section 11.5: the watchdog stops the axis too.
  if (starved && (axRunning || axBusy())) axFaultStop(AF_WATCHDOG);
  uint32_t now = micros();
  axStepper(now);
  readEncoder();
  readInputs();  // interlock, temperature, diode fault, and the switches after this step
  axLogic();
  if (timedActive && (uint32_t)(now - timedStartUs) >= timedLenUs) {
    timedActive = false;
    if (!continuous) setLaser(false, timedReason);
  }
  if (cameraPending && (int32_t)(now - cameraAtUs) >= 0) {
    cameraPending = false; cameraHigh = true; cameraHighAtUs = now; digitalWrite(PIN_CAMERA, HIGH);
  }
  if (cameraHigh && (uint32_t)(now - cameraHighAtUs) >= 100) { cameraHigh = false; digitalWrite(PIN_CAMERA, LOW); }
}
