/* frame: encoding (little-endian fields) and the command parser. Anything that is not
 * a complete, CRC-valid frame is dropped; the parser then looks for the next sync. */
#include "crc16.h"
#include "frame.h"

enum { RX_SYNC0 = 0, RX_SYNC1, RX_LEN, RX_TYPE, RX_PAYLOAD, RX_CRC0, RX_CRC1 };

/* Store a 16-bit value low byte first; returns the next position. */
static uint8_t *put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    return p + 2;
}

/* Store a 32-bit value low byte first; returns the next position. */
static uint8_t *put32(uint8_t *p, uint32_t v)
{
    return put16(put16(p, (uint16_t)v), (uint16_t)(v >> 16));
}

/* Write sync, len and type; the payload follows at buf + 4. */
static void frame_head(uint8_t *buf, uint8_t len, uint8_t type)
{
    buf[0] = FRAME_SYNC0;
    buf[1] = FRAME_SYNC1;
    buf[2] = len;
    buf[3] = type;
}

/* Append the CRC over len, type and payload; returns the frame size [bytes]. */
static uint8_t frame_tail(uint8_t *buf, uint8_t len)
{
    uint8_t n = (uint8_t)(len + 2u);
    put16(&buf[2u + n], crc16(&buf[2], n));
    return (uint8_t)(n + 4u);
}

/* A sample frame of type type: the sample payload, then (has_sd) the sigma, then (a span
 * frame) the span. Returns its size [bytes]. */
static uint8_t encode_sample(uint8_t *buf, const frame_sample_t *s, uint8_t type, uint8_t span)
{
    uint8_t *p = &buf[4];
    uint8_t len = type == FRAME_TYPE_SPAN ? FRAME_SPAN_LEN : FRAME_SAMPLE_LEN;
    if (s->has_sd != 0u) {
        len = (uint8_t)(len + FRAME_SD_LEN);
    }
    frame_head(buf, len, type);
    p = put32(p, s->seq);
    *p++ = s->kit_flags;
    p = put16(p, (uint16_t)s->gyro_z);
    p = put16(p, (uint16_t)s->temp);
    p = put16(p, (uint16_t)s->d_left);
    p = put16(p, (uint16_t)s->d_right);
    p = put32(p, s->yaw_bam);
    p = put32(p, (uint32_t)s->bias_q);
    *p++ = s->manoeuvre;
    *p++ = s->filter_flags;
    if (s->has_sd != 0u) {
        p = put32(p, s->yaw_sd_q16);
    }
    *p = span;                  /* beyond a sample frame's payload: the CRC overwrites it */
    return frame_tail(buf, len);
}

uint8_t frame_encode_sample(uint8_t *buf, const frame_sample_t *s)
{
    return encode_sample(buf, s, FRAME_TYPE_SAMPLE, 1u);
}

uint8_t frame_encode_span(uint8_t *buf, const frame_sample_t *s, uint8_t span)
{
    if (span <= 1u) {
        return encode_sample(buf, s, FRAME_TYPE_SAMPLE, 1u);
    }
    return encode_sample(buf, s, FRAME_TYPE_SPAN, span);
}

uint8_t frame_encode_reply(uint8_t *buf, uint8_t cap, uint8_t command,
                           const char *text, uint8_t text_len)
{
    uint8_t room = (uint8_t)(cap - FRAME_OVERHEAD - 1u);
    if (text_len > room) {
        text_len = room;
    }
    uint8_t len = (uint8_t)(text_len + 1u);
    frame_head(buf, len, FRAME_TYPE_REPLY);
    buf[4] = command;
    for (uint8_t i = 0u; i < text_len; i++) {
        buf[5u + i] = (uint8_t)text[i];
    }
    return frame_tail(buf, len);
}

void frame_parser_init(frame_parser_t *parser)
{
    parser->state = RX_SYNC0;
}

uint8_t frame_parse(frame_parser_t *p, uint8_t byte)
{
    switch (p->state) {
    case RX_SYNC1:
        if (byte == FRAME_SYNC1) {
            p->state = RX_LEN;
        } else if (byte != FRAME_SYNC0) {
            p->state = RX_SYNC0;
        }
        return 0u;
    case RX_LEN:
        if (byte > FRAME_RX_MAX_LEN) {      /* longer than any command: not for us */
            p->state = byte == FRAME_SYNC0 ? RX_SYNC1 : RX_SYNC0;
            return 0u;
        }
        p->len = byte;
        p->count = 0u;
        p->crc = crc16_update(CRC16_INIT, byte);
        p->state = RX_TYPE;
        return 0u;
    case RX_TYPE:
        p->type = byte;
        p->crc = crc16_update(p->crc, byte);
        p->state = p->len == 0u ? RX_CRC0 : RX_PAYLOAD;
        return 0u;
    case RX_PAYLOAD:
        p->payload[p->count++] = byte;
        p->crc = crc16_update(p->crc, byte);
        if (p->count == p->len) {
            p->state = RX_CRC0;
        }
        return 0u;
    case RX_CRC0:
        p->crc_low = byte;
        p->state = RX_CRC1;
        return 0u;
    case RX_CRC1:
        p->state = RX_SYNC0;
        return (uint8_t)(p->crc == (uint16_t)(((uint16_t)byte << 8) | p->crc_low));
    default:
        if (byte == FRAME_SYNC0) {
            p->state = RX_SYNC1;
        }
        return 0u;
    }
}
