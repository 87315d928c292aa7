/* frame: telemetry frames (docs/firmware_contract.md): sample and reply encoding, and a
 * byte-wise parser for command frames. Portable C: the tests compile it natively.
 *   0xA5 0x5A | len u8 | type u8 | payload (len bytes) | crc16 u16 (low byte first) */
#ifndef FRAME_H
#define FRAME_H

#include <stdint.h>

#define FRAME_SYNC0             0xA5u
#define FRAME_SYNC1             0x5Au
#define FRAME_OVERHEAD          6u      /* sync, len, type, crc */
#define FRAME_TYPE_SAMPLE       0x01u
#define FRAME_TYPE_REPLY        0x02u
#define FRAME_TYPE_SPAN         0x03u   /* a sample over several periods: the sample
                                           payload, then the periods (u8, >= 2) */
#define FRAME_CMD_RESET_YAW     0x10u
#define FRAME_CMD_RECALIBRATE   0x11u
#define FRAME_CMD_PING          0x12u
#define FRAME_CMD_FORCE         0x01u   /* a command's optional flags byte: act even while
                                           the wheels move (reset-yaw, recalibrate) */
#define FRAME_EVENT_ENCODER     0x01u   /* reply frame sent unasked: invalid encoder
                                           transitions since reset */
#define FRAME_EVENT_GYRO_CLIP   0x02u   /* reply frame sent unasked: gyro samples at full
                                           scale since reset */
#define FRAME_REFUSED_TEXT      "refused: wheels moving"  /* the reply to a command
                                           refused while the wheels move (echoing it) */
#define FRAME_SAMPLE_LEN        23u     /* sample payload [bytes] */
#define FRAME_SAMPLE_SIZE       (FRAME_OVERHEAD + FRAME_SAMPLE_LEN)
#define FRAME_SPAN_LEN          24u     /* span sample payload [bytes] */
#define FRAME_SPAN_SIZE         (FRAME_OVERHEAD + FRAME_SPAN_LEN)
#define FRAME_SD_LEN            4u      /* the heading's sigma, yaw_sd_q16 u32, after the
                                           sample payload (a method with a sigma) */
#define FRAME_SAMPLE_SD_LEN     27u     /* sample payload with the sigma [bytes] */
#define FRAME_SAMPLE_SD_SIZE    (FRAME_OVERHEAD + FRAME_SAMPLE_SD_LEN)
#define FRAME_SPAN_SD_LEN       28u     /* span sample payload with the sigma [bytes] */
#define FRAME_SPAN_SD_SIZE      (FRAME_OVERHEAD + FRAME_SPAN_SD_LEN)
#define FRAME_SAMPLE_MAX_SIZE   FRAME_SPAN_SD_SIZE  /* the largest sample frame [bytes]:
                                           for TX buffers */
#define FRAME_RX_MAX_LEN        8u      /* longest command payload the parser keeps */

/* Kit flags of the sample frame. */
#define FRAME_KIT_SENSOR_MISSING 0x01u  /* MPU-6050 not initialised / not answering */
#define FRAME_KIT_I2C_ERROR      0x02u  /* the read of this tick failed */
#define FRAME_KIT_LOOP_OVERRUN   0x04u  /* the previous tick's work overran its period */
#define FRAME_KIT_NO_SAMPLE      0x08u  /* the filter did not step: held outputs */
#define FRAME_KIT_BOOT           0x10u  /* first frame after reset */
#define FRAME_KIT_CMD_RESET_YAW  0x20u  /* a reset-yaw command was applied before this step */
#define FRAME_KIT_CMD_RECAL      0x40u  /* a recalibrate command was applied before this step */
#define FRAME_KIT_SENSOR_REINIT  0x80u  /* the sensor is re-checked / re-initialised after a
                                           fault: no sample until it is verified again */

typedef struct {
    uint32_t seq;           /* tick counter since reset (wraps after 2^32 ticks) */
    uint8_t  kit_flags;     /* FRAME_KIT_* */
    int16_t  gyro_z;        /* raw GYRO_ZOUT [LSB] */
    int16_t  temp;          /* raw TEMP_OUT [LSB] */
    int16_t  d_left;        /* [ticks] */
    int16_t  d_right;       /* [ticks] */
    uint32_t yaw_bam;       /* 2^32 per turn */
    int32_t  bias_q;        /* [LSB / 2^YF_RATE_FRAC_BITS] */
    uint8_t  manoeuvre;
    uint8_t  filter_flags;
    uint32_t yaw_sd_q16;    /* the heading's 1-sigma [deg / 2^16] (sent when has_sd) */
    uint8_t  has_sd;        /* nonzero: append yaw_sd_q16 (payload 27, a span 28) */
} frame_sample_t;

typedef struct {
    uint8_t  state;         /* parser state (frame.c) */
    uint8_t  len;           /* payload length of the frame being received [bytes] */
    uint8_t  type;          /* its type */
    uint8_t  count;         /* payload bytes received so far */
    uint16_t crc;           /* running CRC over len, type, payload */
    uint8_t  crc_low;       /* first CRC byte received */
    uint8_t  payload[FRAME_RX_MAX_LEN];
} frame_parser_t;

/* Encode a sample frame into buf (FRAME_SAMPLE_SIZE bytes, FRAME_SAMPLE_SD_SIZE with
 * has_sd); returns its size [bytes]. */
uint8_t frame_encode_sample(uint8_t *buf, const frame_sample_t *sample);

/* Encode the sample of a step over `span` periods into buf: a sample frame when span is
 * 0 or 1, else a span frame (FRAME_SPAN_SIZE bytes, FRAME_SPAN_SD_SIZE with has_sd);
 * returns its size [bytes]. A buffer of FRAME_SAMPLE_MAX_SIZE bytes takes any of them. */
uint8_t frame_encode_span(uint8_t *buf, const frame_sample_t *sample, uint8_t span);

/* Encode a reply (command echoed, then text_len text bytes) into buf of size cap;
 * the text is cut to fit; returns the frame size [bytes]. The text may already lie in
 * place, at buf + 5. */
uint8_t frame_encode_reply(uint8_t *buf, uint8_t cap, uint8_t command,
                           const char *text, uint8_t text_len);

/* Reset the parser to look for a sync. */
void frame_parser_init(frame_parser_t *parser);

/* Feed one received byte; 1 when it completed a CRC-valid frame (type, len, payload). */
uint8_t frame_parse(frame_parser_t *parser, uint8_t byte);

#endif /* FRAME_H */
