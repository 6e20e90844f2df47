// Host harness for the UNTESTED-ON-HARDWARE sketch: runs setup()/loop() on a pseudo-terminal so the
// real host driver can talk to the firmware source (tests/laser_firmware.rs). Serial is the pty;
// pin writes are logged on stdout as JSON lines {"t_ms":..,"laser":"on"|"off"} / {"camera_line":..}.
// Usage: harness LINK   (creates LINK -> the pty; "{"pty":...}" is the first stdout line)
// Environment: INTERLOCK_OPEN=1 holds the interlock input open.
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

static int laserState = 0;
static void logLaser(int on) {
  if (on == laserState) return;
  laserState = on;
  printf("{\"t_ms\":%.1f,\"laser\":\"%s\"}\n", (nowus() - us0) / 1000.0, on ? "on" : "off");
  fflush(stdout);
}
void pinMode(uint8_t, uint8_t) {}
void digitalWrite(uint8_t p, uint8_t v) {
  if (p == 9) logLaser(v != 0);
  if (p == 8 && v) { printf("{\"t_ms\":%.1f,\"camera_line\":1}\n", (nowus() - us0) / 1000.0); fflush(stdout); }
}
void analogWrite(uint8_t p, int v) { if (p == 9) logLaser(v > 0); }
int digitalRead(uint8_t p) { return p == 2 ? (getenv("INTERLOCK_OPEN") ? HIGH : LOW) : HIGH; }
int analogRead(uint8_t) { return 164; }  // TMP36 at about 30 degC

void setup();
void loop();

int main(int argc, char **argv) {
  us0 = nowus();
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
