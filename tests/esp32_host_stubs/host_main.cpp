// TEST STUB: runs the BalanceBug sketch on this computer in virtual time.
//   host_main SECONDS INPUT_FILE  > robot_bytes
// Every loop() call advances micros() by 25 us and fires the step timer's ISR once (40 kHz).
// The host frames of INPUT_FILE reach Serial one every 10 ms from t = 0.1 s (as a 100 Hz host sends them).
// The MPU-6050 reads 1 g on z and a pitch rate of 100 LSB; torque output is the sketch's own.
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "Arduino.h"
#include "Wire.h"

StubSerial Serial;
StubEsp ESP;
StubWire Wire;

static uint32_t now_us = 0;
static void (*isr)(void) = 0;
static uint8_t rx[65536];
static size_t rx_n = 0, rx_at = 0, rx_visible = 0;
static uint8_t reg = 0;
static int reg_at = 0;
static long pin_writes = 0;

uint32_t micros(void) { return now_us; }
void pinMode(int, int) {}
void digitalWrite(int, int) { pin_writes++; }
struct hw_timer_t { int unused; };
static hw_timer_t the_timer;
hw_timer_t *timerBegin(uint32_t) { return &the_timer; }
void timerAttachInterrupt(hw_timer_t *, void (*f)(void)) { isr = f; }
void timerAlarm(hw_timer_t *, uint64_t, bool, uint64_t) {}

void StubSerial::begin(unsigned long) {}
int StubSerial::available() { return (int)(rx_visible - rx_at); }
int StubSerial::read() { return rx_at < rx_visible ? rx[rx_at++] : -1; }
int StubSerial::availableForWrite() { return 4096; }
size_t StubSerial::write(const uint8_t *buf, size_t n) { return fwrite(buf, 1, n, stdout); }
uint32_t StubEsp::getCycleCount() { return now_us * 240u; }

// MPU-6050 registers from 0x3B: ax, ay, az, temp, gx, gy, gz (big-endian)
static const uint8_t mpu[14] = {0x00, 0x00, 0x00, 0x00, 0x20, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x64, 0x00, 0x00};
void StubWire::begin(int, int, uint32_t) {}
void StubWire::beginTransmission(uint8_t) { reg_at = -1; }
size_t StubWire::write(uint8_t v) { if (reg_at < 0) { reg = v; reg_at = 0; } return 1; }
uint8_t StubWire::endTransmission(bool) { return 0; }
size_t StubWire::requestFrom(uint8_t, uint8_t n) { reg_at = reg == 0x3B ? 0 : 14; return n; }
int StubWire::read() { return reg_at < 14 ? mpu[reg_at++] : 0; }

void setup();
void loop();

int main(int argc, char **argv)
{
    double seconds = argc > 1 ? atof(argv[1]) : 1.0;
    if (argc > 2) {
        FILE *f = fopen(argv[2], "rb");
        if (!f) return 2;
        rx_n = fread(rx, 1, sizeof rx, f);
        fclose(f);
    }
    setup();
    while (now_us < (uint32_t)(seconds * 1e6)) {
        if (now_us >= 100000u && now_us % 10000u == 0u && rx_visible < rx_n) {
            while (rx_visible < rx_n && rx[rx_visible] != 0) rx_visible++;
            if (rx_visible < rx_n) rx_visible++;  /* the delimiter */
        }
        loop();
        if (isr) isr();
        now_us += 25u;
    }
    fprintf(stderr, "pin writes %ld\n", pin_writes);
    return 0;
}
