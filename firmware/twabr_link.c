/* twabr_link.c - CRC-16, COBS, frames and the stream decoder of the TWABR robot link. */
#include "twabr_link.h"

uint16_t twabr_crc16(const uint8_t *data, size_t n)
{
    uint16_t crc = 0xFFFFu;
    size_t i;
    int bit;
    for (i = 0; i < n; i++) {
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (bit = 0; bit < 8; bit++) {
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
        }
    }
    return crc;
}

size_t twabr_cobs_encode(const uint8_t *in, size_t n, uint8_t *out)
{
    size_t code_at = 0, o = 1, i;
    uint8_t code = 1;
    for (i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            code++;
            if (code == 0xFFu) { /* a full block of 254 non-zero bytes: no implied zero */
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return o;
}

int twabr_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap)
{
    size_t i = 0, o = 0, j;
    while (i < n) {
        uint8_t code = in[i];
        if (code == 0 || i + code > n) {
            return -1;
        }
        for (j = 1; j < code; j++) {
            if (in[i + j] == 0 || o >= cap) {
                return -1;
            }
            out[o++] = in[i + j];
        }
        i += code;
        if (code < 0xFFu && i < n) {
            if (o >= cap) {
                return -1;
            }
            out[o++] = 0;
        }
    }
    return (int)o;
}

int twabr_payload_size(uint8_t version, uint8_t type)
{
    if (version != TWABR_V1 && version != TWABR_V2) {
        return -1;
    }
    switch (type) {
    case TWABR_SENSOR: return version == TWABR_V1 ? (int)TWABR_SENSOR_V1_SIZE : (int)TWABR_SENSOR_V2_SIZE;
    case TWABR_SYNC: return 4;
    case TWABR_TELEMETRY: return version == TWABR_V2 ? (int)TWABR_TELEMETRY_SIZE : -1;
    case TWABR_INFO: return version == TWABR_V2 ? (int)TWABR_INFO_SIZE : -1;
    case TWABR_TORQUE: return 8;
    case TWABR_ARM: return version == TWABR_V2 ? 1 : 0;
    case TWABR_DISARM: return 0;
    case TWABR_HEARTBEAT: return 0;
    case TWABR_REFERENCE: return version == TWABR_V2 ? 8 : -1;
    default: return -1;
    }
}

int twabr_type_slot(uint8_t type)
{
    switch (type) {
    case TWABR_SENSOR: return 0;
    case TWABR_SYNC: return 1;
    case TWABR_TELEMETRY: return 2;
    case TWABR_TORQUE: return 3;
    case TWABR_ARM: return 4;
    case TWABR_DISARM: return 5;
    case TWABR_HEARTBEAT: return 6;
    case TWABR_REFERENCE: return 7;
    default: return -1;
    }
}

size_t twabr_frame_encode(uint8_t version, uint8_t type, uint16_t seq, const uint8_t *payload, size_t n,
                          uint8_t *wire)
{
    uint8_t raw[TWABR_MAX_FRAME];
    size_t len;
    uint16_t crc;
    int size = twabr_payload_size(version, type);
    if (size < 0 || (size_t)size != n) {
        return 0;
    }
    raw[0] = version;
    raw[1] = type;
    twabr_put_u16(raw + 2, seq);
    if (n > 0) {
        memcpy(raw + TWABR_HEADER_SIZE, payload, n);
    }
    crc = twabr_crc16(raw, TWABR_HEADER_SIZE + n);
    twabr_put_u16(raw + TWABR_HEADER_SIZE + n, crc);
    len = twabr_cobs_encode(raw, TWABR_HEADER_SIZE + n + TWABR_CRC_SIZE, wire);
    wire[len] = 0;
    return len + 1;
}

void twabr_put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

void twabr_put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)(v >> 24);
}

void twabr_put_f32(uint8_t *p, float v)
{
    uint32_t bits;
    memcpy(&bits, &v, sizeof bits); /* IEEE 754 single on every supported target */
    twabr_put_u32(p, bits);
}

uint16_t twabr_get_u16(const uint8_t *p)
{
    return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));
}

uint32_t twabr_get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

float twabr_get_f32(const uint8_t *p)
{
    uint32_t bits = twabr_get_u32(p);
    float v;
    memcpy(&v, &bits, sizeof v);
    return v;
}

void twabr_decoder_init(twabr_decoder_t *d, uint8_t accept, uint8_t versions)
{
    memset(d, 0, sizeof *d);
    d->accept = accept;
    d->versions = versions;
}

void twabr_decoder_new_session(twabr_decoder_t *d)
{
    d->have_seq = 0;
}

/* A complete encoded frame (no delimiter): 1 if valid and new, counted either way. */
static int parse(twabr_decoder_t *d, const uint8_t *encoded, size_t n, twabr_frame_t *out)
{
    uint8_t raw[TWABR_MAX_FRAME];
    int len = twabr_cobs_decode(encoded, n, raw, sizeof raw);
    size_t body;
    uint8_t version, type;
    uint16_t seq;
    int slot, size;
    if (len < (int)(TWABR_HEADER_SIZE + TWABR_CRC_SIZE)) {
        d->stats.malformed++;
        return 0;
    }
    body = (size_t)len - TWABR_CRC_SIZE;
    if (twabr_crc16(raw, body) != twabr_get_u16(raw + body)) {
        d->stats.crc_errors++;
        return 0;
    }
    version = raw[0];
    type = raw[1];
    seq = twabr_get_u16(raw + 2);
    slot = twabr_type_slot(type);
    size = (version >= 1 && version <= 8 && (d->versions >> (version - 1)) & 1u) ? twabr_payload_size(version, type)
                                                                               : -1;
    if (slot < 0 || !((d->accept >> slot) & 1u) || size < 0 || body != TWABR_HEADER_SIZE + (size_t)size) {
        d->stats.malformed++;
        return 0;
    }
    if ((d->have_seq >> slot) & 1u) {
        uint16_t ahead = (uint16_t)(seq - d->last_seq[slot]);
        if (ahead == 0 || ahead >= TWABR_REPLAY_WINDOW) {
            d->stats.replayed++;
            return 0;
        }
    }
    d->last_seq[slot] = seq;
    d->have_seq |= (uint8_t)(1u << slot);
    d->stats.frames++;
    out->version = version;
    out->type = type;
    out->seq = seq;
    out->len = (uint8_t)size;
    memcpy(out->payload, raw + TWABR_HEADER_SIZE, (size_t)size);
    return 1;
}

int twabr_decoder_push(twabr_decoder_t *d, uint8_t byte, twabr_frame_t *out)
{
    int valid;
    if (byte == 0) {
        if (d->discarding) {
            d->discarding = 0;
            d->n = 0;
            return 0;
        }
        if (d->n == 0) {
            return 0;
        }
        valid = parse(d, d->buf, d->n, out);
        d->n = 0;
        return valid;
    }
    if (d->discarding) {
        return 0;
    }
    if (d->n >= TWABR_MAX_ENCODED) {
        d->stats.oversized++;
        d->discarding = 1;
        d->n = 0;
        return 0;
    }
    d->buf[d->n++] = byte;
    return 0;
}
