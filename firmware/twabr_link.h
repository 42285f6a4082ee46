/* twabr_link.h - framing of the TWABR robot link (docs/protocol.md, versions 1 and 2).
 *
 * A frame is  version u8 | type u8 | seq u16 | payload | crc u16  (little-endian), the CRC
 * being CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR) of every
 * byte before it; the frame is COBS-encoded and followed by one 0x00 delimiter.
 * No heap, no recursion: a decoder is a small struct the caller owns (static storage).
 */
#ifndef TWABR_LINK_H
#define TWABR_LINK_H

#include <stdint.h>
#include <string.h>

#ifdef __cplusplus
extern "C" {
#endif

#define TWABR_V1 1u
#define TWABR_V2 2u

/* Message types. */
#define TWABR_SENSOR    0x01u /* robot -> host */
#define TWABR_SYNC      0x02u /* robot -> host, lockstep test mode only */
#define TWABR_TELEMETRY 0x03u /* robot -> host, v2 onboard mode */
#define TWABR_INFO      0x04u /* robot -> host, v2: the robot's actuator and command unit (session start) */
#define TWABR_TORQUE    0x10u /* host -> robot */
#define TWABR_ARM       0x11u
#define TWABR_DISARM    0x12u
#define TWABR_HEARTBEAT 0x13u
#define TWABR_REFERENCE 0x14u /* host -> robot, v2 */

/* ARM's mode byte (v2). */
#define TWABR_MODE_HOST    0u
#define TWABR_MODE_ONBOARD 1u

/* INFO's actuator byte (the robot file's actuator: type) and unit byte (the command's unit:
 * what TORQUE and TELEMETRY's T_r, T_l carry). */
#define TWABR_ACTUATOR_TORQUE   0u /* an ideal torque source: N m */
#define TWABR_ACTUATOR_DC_MOTOR 1u /* a DC motor on PWM: V (duty = V / V_max) */
#define TWABR_ACTUATOR_STEPPER  2u /* a stepper behind a step/direction driver: rad/s^2 */
#define TWABR_UNIT_NM       0u
#define TWABR_UNIT_VOLT     1u
#define TWABR_UNIT_RAD_S2   2u

/* Flags (u16, both versions). */
#define TWABR_FLAG_ARMED      (1u << 0)
#define TWABR_FLAG_FELL       (1u << 1)
#define TWABR_FLAG_WATCHDOG   (1u << 2)
#define TWABR_FLAG_ACK_VALID  (1u << 3) /* v2: ack_seq holds a real seq */
#define TWABR_FLAG_ONBOARD    (1u << 4) /* armed in onboard mode */
#define TWABR_FLAG_STEPS_LOST (1u << 5) /* reserved for stepper robots */
#define TWABR_FLAG_HOLD       (1u << 6) /* v2: the host was lost; the robot's controller holds it in place */
#define TWABR_FLAG_CAN_HOLD   (1u << 7) /* v2: built with a controller: a lost host is a HOLD, not a stop */

/* Payload sizes. */
#define TWABR_SENSOR_V1_SIZE 26u
#define TWABR_SENSOR_V2_SIZE 28u
#define TWABR_TELEMETRY_SIZE 52u
#define TWABR_INFO_SIZE 8u /* u8 actuator, u8 unit, u16 reserved (0), f32 command limit (in the unit) */

#define TWABR_HEADER_SIZE 4u
#define TWABR_CRC_SIZE 2u
#define TWABR_MAX_PAYLOAD 52u
#define TWABR_MAX_FRAME (TWABR_HEADER_SIZE + TWABR_MAX_PAYLOAD + TWABR_CRC_SIZE) /* 58 */
#define TWABR_MAX_ENCODED (TWABR_MAX_FRAME + TWABR_MAX_FRAME / 254u + 1u)        /* 59, without the 0x00 */
#define TWABR_MAX_WIRE (TWABR_MAX_ENCODED + 1u)                                 /* 60, with it */

/* A newer seq is 0 < (seq - last) mod 65536 < TWABR_REPLAY_WINDOW. */
#define TWABR_REPLAY_WINDOW 32768u

/* CRC-16/CCITT-FALSE of n bytes (check value of "123456789": 0x29B1). */
uint16_t twabr_crc16(const uint8_t *data, size_t n);

/* COBS. encode: out needs n + n / 254 + 1 bytes; returns the encoded length (no delimiter).
 * decode: returns the decoded length, or -1 for a malformed encoding or one longer than cap. */
size_t twabr_cobs_encode(const uint8_t *in, size_t n, uint8_t *out);
int twabr_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);

/* Payload size of a type in a protocol version, -1 if the type does not exist in it. */
int twabr_payload_size(uint8_t version, uint8_t type);

/* One frame on the wire, delimiter included, into wire[TWABR_MAX_WIRE]; returns its length,
 * 0 if the type/version/size are not a valid combination. */
size_t twabr_frame_encode(uint8_t version, uint8_t type, uint16_t seq, const uint8_t *payload, size_t n,
                          uint8_t *wire);

/* Little-endian packing helpers (alignment- and endianness-independent). */
void twabr_put_u16(uint8_t *p, uint16_t v);
void twabr_put_u32(uint8_t *p, uint32_t v);
void twabr_put_f32(uint8_t *p, float v);
uint16_t twabr_get_u16(const uint8_t *p);
uint32_t twabr_get_u32(const uint8_t *p);
float twabr_get_f32(const uint8_t *p);

typedef struct {
    uint8_t version;
    uint8_t type;
    uint16_t seq;
    uint8_t len; /* payload bytes */
    uint8_t payload[TWABR_MAX_PAYLOAD];
} twabr_frame_t;

typedef struct {
    uint32_t frames;     /* valid frames returned */
    uint32_t crc_errors;
    uint32_t malformed;  /* bad COBS, version, type or size */
    uint32_t oversized;  /* a run longer than any valid encoded frame */
    uint32_t replayed;   /* seq not newer than the last of its type */
} twabr_link_stats_t;

#define TWABR_TYPE_SLOTS 8u /* SENSOR, SYNC, TELEMETRY, TORQUE, ARM, DISARM, HEARTBEAT, REFERENCE */

/* A stream decoder: one per connection (replay tracking lasts as long as it). */
typedef struct {
    uint8_t buf[TWABR_MAX_ENCODED];
    uint8_t n;
    uint8_t discarding; /* inside an oversized run, until the next delimiter */
    uint8_t accept;     /* bit i: type slot i accepted (twabr_type_slot) */
    uint8_t versions;   /* bit v-1: version v accepted */
    uint8_t have_seq;   /* bit i: last_seq[i] is valid */
    uint16_t last_seq[TWABR_TYPE_SLOTS];
    twabr_link_stats_t stats;
} twabr_decoder_t;

/* Slot of a message type (0..7), -1 for an unknown type. */
int twabr_type_slot(uint8_t type);

/* accept: bit mask over type slots (TWABR_ACCEPT_HOST_FRAMES for a robot); versions: bit v-1 for version v. */
#define TWABR_ACCEPT_ROBOT_FRAMES 0x07u /* SENSOR, SYNC, TELEMETRY: what a host accepts */
#define TWABR_ACCEPT_HOST_FRAMES 0xF8u  /* TORQUE, ARM, DISARM, HEARTBEAT, REFERENCE: what a robot accepts */
void twabr_decoder_init(twabr_decoder_t *d, uint8_t accept, uint8_t versions);
/* Forget the replay history (a new connection); counters and any partial frame are kept. */
void twabr_decoder_new_session(twabr_decoder_t *d);
/* Feed one byte; returns 1 and fills *out when it completes a valid, new frame, else 0. Never fails. */
int twabr_decoder_push(twabr_decoder_t *d, uint8_t byte, twabr_frame_t *out);

#ifdef __cplusplus
}
#endif

#endif /* TWABR_LINK_H */
