// TEST STUB of the Arduino-ESP32 API: just enough to compile and run the BalanceBug sketch on
// this computer in virtual time (tests/test_firmware_core.py). Not an ESP32, not Arduino.
#ifndef TWABR_STUB_ARDUINO_H
#define TWABR_STUB_ARDUINO_H
#include <math.h>
#include <stddef.h>
#include <stdint.h>

#define HIGH 1
#define LOW 0
#define OUTPUT 1
#define PI 3.14159265358979323846
#define IRAM_ATTR
#define ESP_ARDUINO_VERSION_MAJOR 3
#define constrain(x, lo, hi) ((x) < (lo) ? (lo) : ((x) > (hi) ? (hi) : (x)))

typedef int portMUX_TYPE;
#define portMUX_INITIALIZER_UNLOCKED 0
#define portENTER_CRITICAL(m) ((void)(m))
#define portEXIT_CRITICAL(m) ((void)(m))
#define portENTER_CRITICAL_ISR(m) ((void)(m))
#define portEXIT_CRITICAL_ISR(m) ((void)(m))

uint32_t micros(void);
void pinMode(int pin, int mode);
void digitalWrite(int pin, int value);

struct hw_timer_t;
hw_timer_t *timerBegin(uint32_t frequency);
void timerAttachInterrupt(hw_timer_t *timer, void (*isr)(void));
void timerAlarm(hw_timer_t *timer, uint64_t alarm, bool autoreload, uint64_t reload_count);

class StubSerial {
public:
    void begin(unsigned long baud);
    int available();
    int read();
    int availableForWrite();
    size_t write(const uint8_t *buf, size_t n);
};
extern StubSerial Serial;

class StubEsp {
public:
    uint32_t getCycleCount();
};
extern StubEsp ESP;
#endif
