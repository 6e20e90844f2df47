// Host harness for the UNTESTED-ON-HARDWARE sketch: runs setup()/loop() on a pseudo-terminal so the
// real host driver can talk to the firmware source (tests/suite/laser_firmware.rs). Serial is the pty;
// pin writes are logged on stdout as JSON lines {"t_ms":..,"laser":"on"|"off"} / {"camera_line":..}.
// Usage: harness LINK   (creates LINK -> the pty; "{"pty":...}" is the first stdout line)
// Environment: INTERLOCK_OPEN=1 holds the interlock input open; INTERLOCK_FILE=PATH holds it open
// while PATH exists. The axis: a motor on STEP (4) / DIR (5) moves a carriage 3.125 um a step
// (no backlash) that closes the home switch (7) at <= 0 mm, the low limit (10) at <= -3 mm and the
// high limit (11) at >= AXIS_LIMIT_HIGH_MM (305); the motor encoder (12, 13) counts the steps the
// motor made. AXIS_START_MM (6) is the carriage at power-up; MISS_STEPS=AFTER:N loses N steps once
// the driver has been sent AFTER steps.
#include "Arduino.h"
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <stdio.h>
#include <stdlib.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

SerialStub Serial;
static int peekc = -1;
int SerialStub::available() {
  if (peekc >= 0) return 1;
  unsigned char c;
  if (::read(fd, &c, 1) == 1) { peekc = c; return 1; }
  return 0;
}
int SerialStub::read() { int c = peekc; peekc = -1; return c; }
size_t SerialStub::write(uint8_t c) { return ::write(fd, &c, 1) == 1 ? 1 : 0; }
size_t SerialStub::write(const uint8_t *b, size_t n) { ssize_t r = ::write(fd, b, n); return r > 0 ? (size_t)r : 0; }

static uint64_t us0;
static uint64_t nowus() { timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec * 1000000ull + t.tv_nsec / 1000; }
uint32_t millis() { return (uint32_t)((nowus() - us0) / 1000); }
uint32_t micros() { return (uint32_t)(nowus() - us0); }

static double carriageMm = 6.0, limitHighMm = 305.0;
static const double MM_PER_STEP = 0.003125;
static long motorSteps = 0, stepsSent = 0, missAfter = -1, missCount = 0;
static int dirPin = 0;

static int laserState = 0;
static void logLaser(int on) {
  if (on == laserState) return;
  laserState = on;
  printf("{\"t_ms\":%.1f,\"laser\":\"%s\"}\n", (nowus() - us0) / 1000.0, on ? "on" : "off");
  fflush(stdout);
}
void pinMode(uint8_t, uint8_t) {}
void digitalWrite(uint8_t p, uint8_t v) {
  if (p == 5) dirPin = v;
  if (p == 4 && v) {
    stepsSent++;
    if (missAfter >= 0 && stepsSent > missAfter && missCount > 0) { missCount--; return; }
    motorSteps += dirPin ? 1 : -1;
    carriageMm += dirPin ? MM_PER_STEP : -MM_PER_STEP;
  }
  if (p == 9) logLaser(v != 0);
  if (p == 8 && v) { printf("{\"t_ms\":%.1f,\"camera_line\":1}\n", (nowus() - us0) / 1000.0); fflush(stdout); }
}
void analogWrite(uint8_t p, int v) { if (p == 9) logLaser(v > 0); }
static int interlockOpen() {
  if (getenv("INTERLOCK_OPEN")) return 1;
  const char *f = getenv("INTERLOCK_FILE");
  return f && access(f, F_OK) == 0;
}
int digitalRead(uint8_t p) {
  long phase = ((motorSteps % 4) + 4) % 4;  // Gray code: 00, 10, 11, 01
  switch (p) {
    case 2: return interlockOpen() ? HIGH : LOW;
    case 7: return carriageMm <= 0.0 ? LOW : HIGH;
    case 10: return carriageMm <= -3.0 ? LOW : HIGH;
    case 11: return carriageMm >= limitHighMm ? LOW : HIGH;
    case 12: return (phase == 1 || phase == 2) ? HIGH : LOW;
    case 13: return (phase == 2 || phase == 3) ? HIGH : LOW;
    default: return HIGH;
  }
}
int analogRead(uint8_t) { return 164; }  // TMP36 at about 30 degC

void setup();
void loop();

int main(int argc, char **argv) {
  us0 = nowus();
  if (getenv("AXIS_START_MM")) carriageMm = atof(getenv("AXIS_START_MM"));
  if (getenv("AXIS_LIMIT_HIGH_MM")) limitHighMm = atof(getenv("AXIS_LIMIT_HIGH_MM"));
  if (getenv("MISS_STEPS")) sscanf(getenv("MISS_STEPS"), "%ld:%ld", &missAfter, &missCount);
  int m, s;
  char name[128];
  if (openpty(&m, &s, name, NULL, NULL) != 0) { perror("openpty"); return 1; }
  termios t;
  tcgetattr(s, &t); cfmakeraw(&t); tcsetattr(s, TCSANOW, &t);
  if (argc > 1) { unlink(argv[1]); if (symlink(name, argv[1]) != 0) { perror("symlink"); return 1; } }
  printf("{\"pty\":\"%s\"}\n", name);
  fflush(stdout);
  close(s);
  // Power comes with the USB plug: wait for the host to open the port, then boot.
  for (;;) { pollfd p{m, POLLIN, 0}; poll(&p, 1, 5); if (!(p.revents & POLLHUP)) break; }
  fcntl(m, F_SETFL, O_NONBLOCK);
  Serial.fd = m;
  usleep(50000);
  setup();
  for (;;) { loop(); usleep(100); }
}
