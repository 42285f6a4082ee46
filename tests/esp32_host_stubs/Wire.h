// TEST STUB of Arduino's Wire (I2C): an MPU-6050 that reads a fixed, settable register block.
#ifndef TWABR_STUB_WIRE_H
#define TWABR_STUB_WIRE_H
#include <stddef.h>
#include <stdint.h>

class StubWire {
public:
    void begin(int sda, int scl, uint32_t frequency);
    void beginTransmission(uint8_t address);
    size_t write(uint8_t value);
    uint8_t endTransmission(bool stop = true);
    size_t requestFrom(uint8_t address, uint8_t n);
    int read();
};
extern StubWire Wire;
#endif
