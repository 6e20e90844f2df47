#pragma once
#include <stdint.h>
#include <stddef.h>
#define HIGH 1
#define LOW 0
#define OUTPUT 1
#define INPUT_PULLUP 2
#define A0 14
struct SerialStub { int fd = -1; void begin(long){} int available(); int read(); size_t write(uint8_t); size_t write(const uint8_t*, size_t n); };
extern SerialStub Serial;
void pinMode(uint8_t, uint8_t); void digitalWrite(uint8_t, uint8_t); int digitalRead(uint8_t);
void analogWrite(uint8_t, int); int analogRead(uint8_t); uint32_t millis(); uint32_t micros();
