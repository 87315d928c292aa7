/* main: the kit's 50 Hz loop on the ATmega328P.
 *
 * Timer1 (CTC) ticks at kit.sample_hz; between ticks the CPU sleeps (SLEEP_MODE_IDLE:
 * UART and timers keep running). Each tick, with PB0 ("busy") high:
 *   1. take the encoder increments (atomic snapshot),
 *   2. one MPU-6050 step: its checks and the burst read, or one step of its
 *      initialisation,
 *   3. step the filter if there is a gyro sample that can be trusted, once for every
 *      period it covers (after ticks without one; else NO_SAMPLE: outputs held),
 *   4. queue the sample frame (and an encoder event when invalid transitions were
 *      seen), handle received commands (those that change the state are refused while
 *      the wheels move, unless forced), feed the watchdog.
 */
#include <stdint.h>
#include <string.h>
#include <avr/boot.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/pgmspace.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include "kit_config.h"
#include "enc.h"
#include "frame.h"
#include "mpu.h"
#include "twi.h"
#include "uart.h"
#include "yaw_filter.h"

#define BUSY_DDR    DDRB
#define BUSY_PORT   PORTB
#define BUSY_BIT    PORTB0
#define TX_MAX      96u     /* largest frame sent [bytes]: the ping reply */


/* The filter's state and last outputs, kept over a watchdog or brown-out reset (".noinit":
 * the C start-up leaves it as the reset found it). After each step the state is sealed:
 * `sum` is keep_sum() of filter and out, `magic` KEEP_MAGIC; anything that changes the
 * state before the next step (the step itself, a command, the kit's own recalibration)
 * clears `magic` first, so a reset in between starts afresh. At start-up the state is
 * taken as it is (no yf_init) only when MCUSR says watchdog or brown-out and not power-on,
 * and the seal holds (docs/firmware.md, "Resets while driving"). */
typedef struct {
    yf_state_t  filter;
    yf_output_t out;            /* last outputs, held while the filter does not step */
    int16_t     in[4];          /* the last step's gyro_z, temp, d_left, d_right: a BOOT
                                   frame after a kept state repeats that step */
    uint16_t    magic;          /* KEEP_MAGIC while `sum` is the state's */
    uint32_t    sum;            /* keep_sum() of filter and out */
} keep_t;

#define KEEP_MAGIC  0xC35Au
#define KEEP_BYTES  (sizeof(yf_state_t) + sizeof(yf_output_t) + 4u * sizeof(int16_t))
typedef char keep_fits_a_count[KEEP_BYTES < 65536u ? 1 : -1];

typedef struct {
    mpu_t          mpu;
    frame_parser_t rx;
    uint32_t       seq;         /* sequence number (tick) of the next frame */
    uint8_t        carry_flags; /* kit flags for the next frame (BOOT, LOOP_OVERRUN) */
    uint8_t        rx_idle;     /* ticks without a received byte, up to KIT_RX_GAP_TICKS */
    uint8_t        ping_pending; /* a ping to answer: the reply waits for room in the TX
                                   ring (pings asked again meanwhile get that one reply) */
    uint8_t        enc_event;   /* invalid transitions seen since the last event frame */
    uint16_t       event_wait;  /* ticks before the next event frame may go */
    uint16_t       invalid[2];  /* invalid encoder transitions since reset, left / right
                                   (saturating) */
    uint8_t        clip_event;  /* clipped gyro samples seen since the last clip event */
    uint16_t       clip_wait;   /* ticks before the next clip event frame may go */
    uint16_t       clipped;     /* gyro samples at full scale since reset (saturating) */
    int16_t        gap_left;    /* encoder increments of the periods whose samples wait in */
    int16_t        gap_right;   /* the FIFO (mpu_pending), this tick's included */
    uint8_t        still;       /* ticks since the wheels last moved, up to KIT_STILL_TICKS
                                   (motion_update; 0 from reset) */
    int8_t         net[2];      /* left, right: net counts since then (-1, 0 or +1) */
    uint8_t        refused;     /* REFUSED_* of the commands refused this tick */
} kit_t;

#define REFUSED_RESET   0x01u
#define REFUSED_RECAL   0x02u

static kit_t kit;
static keep_t keep __attribute__((section(".noinit")));
static uint8_t kept;            /* 1: this reset kept the filter's state (ping: kept=1) */
static uint8_t efuse;           /* the extended fuse byte as read at start-up (ping) */
static uint8_t tx_frame[TX_MAX];    /* the frame being built (static: beyond the reach of
                                       the stack's displacement addressing it cost code) */
static volatile uint8_t tick_pending;           /* ticks not yet handled (Timer1 ISR) */
static uint8_t reset_cause __attribute__((section(".noinit")));

/* Runs before .data/.bss are set up: keep the reset cause, stop a watchdog that a
 * watchdog reset left running (avr-libc <avr/wdt.h> notes). MCUSR is the cause only when
 * nothing ran before the firmware (no bootloader, or one that leaves MCUSR alone): a
 * bootloader that cleared it left 0, reported as unknown. Stock Optiboot 4.x (the Uno's)
 * clears it without passing its value on; later Optiboots pass it in r2, but the
 * firmware cannot tell which bootloader ran, so r2 is not read (docs/firmware.md). */
void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void)
{
    reset_cause = MCUSR;
    MCUSR = 0u;
    wdt_disable();
}

/* Two running 16-bit sums over the kept bytes (Fletcher's, modulo 2^16), seeded with the
 * struct's size: a state left by another image or by power-on garbage fails it. About
 * 8 cycles a byte, once a tick. */
static uint32_t keep_sum(void)
{
    const uint8_t *p = (const uint8_t *)&keep;
    uint16_t a = (uint16_t)KEEP_BYTES;
    uint16_t b = KEEP_MAGIC;
    for (uint16_t i = 0u; i < (uint16_t)KEEP_BYTES; i++) {
        a = (uint16_t)(a + p[i]);
        b = (uint16_t)(b + a);
    }
    return ((uint32_t)b << 16) | a;
}

/* Whether the state in .noinit is to be taken over: a watchdog or brown-out reset (not
 * power-on, not the reset pin, not unknown: a bootloader that cleared MCUSR), and the
 * seal holds. */
static uint8_t keep_valid(void)
{
    if ((reset_cause & (uint8_t)(_BV(WDRF) | _BV(BORF))) == 0u
        || (reset_cause & (uint8_t)(_BV(PORF) | _BV(EXTRF))) != 0u) {
        return 0u;
    }
    return (uint8_t)(keep.magic == KEEP_MAGIC && keep.sum == keep_sum());
}

/* Timer1 compare match: one tick. */
ISR(TIMER1_COMPA_vect)
{
    if (tick_pending != 0xFFu) {
        tick_pending++;
    }
}

/* Timer1 in CTC mode at kit.sample_hz. A compare flag left set (by a bootloader that
 * ran Timer1, or a match while the timer was being set up) is cleared before its
 * interrupt is enabled, so the first tick comes a whole period after this. */
static void timer_init(void)
{
    TCCR1A = 0u;
    TCCR1B = (uint8_t)(_BV(WGM12) | KIT_TIMER1_CS);
    OCR1A = KIT_TIMER1_OCR1A;
    TCNT1 = 0u;
    TIFR1 = (uint8_t)(_BV(OCF1A) | _BV(OCF1B) | _BV(TOV1) | _BV(ICF1));   /* 1 clears */
    TIMSK1 = _BV(OCIE1A);
}

/* Sleep until a tick is pending; returns the ticks since the last call (>= 1). */
static uint8_t wait_tick(void)
{
    for (;;) {
        cli();
        uint8_t n = tick_pending;
        if (n != 0u) {
            tick_pending = 0u;
            sei();
            return n;
        }
        sleep_enable();
        sei();                  /* the instruction after sei runs first: no lost wake-up */
        sleep_cpu();
        sleep_disable();
    }
}

/* A reply frame's text is written where frame_encode_reply() puts it, after sync, len,
 * type and the command byte (so no second copy of it is kept): a template from flash
 * whose fields are then filled in at their places. */
#define TEXT_AT     5u
#define TEXT_MAX    (TX_MAX - FRAME_OVERHEAD - 1u)      /* longest text [bytes] */
#define PLACE(s)    ((uint8_t)(TEXT_AT + sizeof(s) - 1u))  /* after the text s, in the frame */

/* Copy a template of n bytes into the frame. */
static void text_from_P(uint8_t *buf, const char *s, uint8_t n)
{
    memcpy_P(&buf[TEXT_AT], s, n);
}

/* A hex digit. */
static uint8_t hex_digit(uint8_t v)
{
    return (uint8_t)(v < 10u ? '0' + v : 'a' - 10 + v);
}

/* Two hex digits of v at p. */
static void hex8(uint8_t *p, uint8_t v)
{
    p[0] = hex_digit((uint8_t)(v >> 4));
    p[1] = hex_digit((uint8_t)(v & 0x0Fu));
}

/* Four hex digits of v at p. */
static void hex16(uint8_t *p, uint16_t v)
{
    hex8(p, (uint8_t)(v >> 8));
    hex8(&p[2], (uint8_t)v);
}

/* Queue the reply frame whose n text bytes are in place (a write refused is counted by
 * uart). */
static void text_send(uint8_t *buf, uint8_t command, uint8_t n)
{
    (void)uart_write(buf, frame_encode_reply(buf, TX_MAX, command,
                                             (const char *)&buf[TEXT_AT], n));
}

#define PING_RESET  "yawkit-fw " KIT_FW_VERSION " profile=" KIT_PROFILE_ID " reset=0x"
#define PING_WHO    PING_RESET "?? whoami=0x"
#define PING_DROP   PING_WHO "?? txdrop=0x"
#define PING_KEPT   PING_DROP "???? kept="
#define PING_EFUSE  PING_KEPT "? efuse=0x"
static const char ping_text[] PROGMEM = PING_EFUSE "??";
typedef char ping_fits_tx_max[sizeof(ping_text) - 1u <= TEXT_MAX ? 1 : -1];
#define PING_FRAME_BYTES ((uint8_t)(sizeof(ping_text) - 1u + 1u + FRAME_OVERHEAD))

/* Queue the reply to ping: version, profile id, reset cause (?? when a bootloader cleared
 * it: not known), last WHO_AM_I, the frames the TX ring had no room for since reset,
 * whether the reset kept the filter's state, the extended fuse (its BODLEVEL bits: the
 * brown-out reset level). */
static void send_version(uint8_t *buf)
{
    text_from_P(buf, ping_text, (uint8_t)(sizeof(ping_text) - 1u));
    if (reset_cause != 0u) {
        hex8(&buf[PLACE(PING_RESET)], reset_cause);
    }
    hex8(&buf[PLACE(PING_WHO)], kit.mpu.who_am_i);
    hex16(&buf[PLACE(PING_DROP)], uart_dropped());
    buf[PLACE(PING_KEPT)] = (uint8_t)('0' + kept);
    hex8(&buf[PLACE(PING_EFUSE)], efuse);
    text_send(buf, FRAME_CMD_PING, (uint8_t)(sizeof(ping_text) - 1u));
}

#define ENC_LEFT    "enc_invalid left=0x"
#define ENC_RIGHT   ENC_LEFT "???? right=0x"
static const char enc_text[] PROGMEM = ENC_RIGHT "????";

/* Queue an encoder event: the invalid transitions since reset, left and right, in hex. */
static void send_encoder_event(uint8_t *buf)
{
    text_from_P(buf, enc_text, (uint8_t)(sizeof(enc_text) - 1u));
    hex16(&buf[PLACE(ENC_LEFT)], kit.invalid[0]);
    hex16(&buf[PLACE(ENC_RIGHT)], kit.invalid[1]);
    text_send(buf, FRAME_EVENT_ENCODER, (uint8_t)(sizeof(enc_text) - 1u));
}

#define CLIP_N      "gyro_clipped n=0x"
static const char clip_text[] PROGMEM = CLIP_N "????";

/* Queue a clip event: the gyro samples at full scale since reset, in hex. */
static void send_clip_event(uint8_t *buf)
{
    text_from_P(buf, clip_text, (uint8_t)(sizeof(clip_text) - 1u));
    hex16(&buf[PLACE(CLIP_N)], kit.clipped);
    text_send(buf, FRAME_EVENT_GYRO_CLIP, (uint8_t)(sizeof(clip_text) - 1u));
}

/* Add n to a saturating total. */
static void add_saturating(uint16_t *total, uint8_t n)
{
    uint16_t sum = (uint16_t)(*total + n);
    *total = sum < *total ? 0xFFFFu : sum;
}

/* An event that may go once its wait is over: 1 (and the wait restarted) when it is
 * pending and may go now; the wait counts down every tick. */
static uint8_t event_due(uint8_t *pending, uint16_t *wait)
{
    if (*wait != 0u) {
        (*wait)--;
        return 0u;
    }
    if (!*pending) {
        return 0u;
    }
    *pending = 0u;
    *wait = (uint16_t)(KIT_ENC_EVENT_TICKS - 1u);
    return 1u;
}

static const char refused_text[] PROGMEM = FRAME_REFUSED_TEXT;

/* Queue the reply to a command refused while the wheels move: the command echoed, then
 * the text. */
static void send_refused(uint8_t *buf, uint8_t command)
{
    text_from_P(buf, refused_text, (uint8_t)(sizeof(refused_text) - 1u));
    text_send(buf, command, (uint8_t)(sizeof(refused_text) - 1u));
}

/* One wheel's part of motion_update: 1 when it moved in this tick (its increment alone
 * is 2 counts or more either way, or its net count since the last move reaches +-2). */
static uint8_t wheel_moved(int8_t *net, int16_t d)
{
    if ((uint16_t)((uint16_t)d + 1u) > 2u) {
        return 1u;
    }
    int8_t n = (int8_t)(*net + (int8_t)d);
    if ((uint8_t)((uint8_t)n + 1u) > 2u) {
        return 1u;
    }
    *net = n;
    return 0u;
}

/* Whether the wheels move, from this tick's increments: a move of either wheel starts
 * the count of still ticks again, and the net counts; one count back and forth (an
 * encoder resting on an edge) is no move (host/kit/motion.py mirrors this). */
static void motion_update(int16_t d_left, int16_t d_right)
{
    uint8_t moved = wheel_moved(&kit.net[0], d_left);
    moved |= wheel_moved(&kit.net[1], d_right);
    if (moved) {
        kit.still = 0u;
        kit.net[0] = 0;
        kit.net[1] = 0;
    } else if (kit.still < KIT_STILL_TICKS) {
        kit.still++;
    }
}

/* Apply the commands received since the last tick; they act from the next step on. A
 * command that changes the kit's state is refused while the wheels move (anyone in the
 * Bluetooth module's range can send one), unless its flags byte says FRAME_CMD_FORCE:
 * nothing changes, no flag is set, and a reply says so. */
static void handle_commands(uint8_t *buf)
{
    uint8_t byte;
    uint8_t received = 0u;
    while (uart_read(&byte)) {
        received = 1u;
        if (!frame_parse(&kit.rx, byte) || kit.rx.len > 1u) {
            continue;
        }
        uint8_t flags = kit.rx.len != 0u ? kit.rx.payload[0] : 0u;
        if ((flags & (uint8_t)~FRAME_CMD_FORCE) != 0u) {
            continue;                       /* flags this firmware does not know */
        }
        uint8_t refuse = (uint8_t)(flags == 0u && kit.still < KIT_STILL_TICKS);
        switch (kit.rx.type) {
        case FRAME_CMD_RESET_YAW:
            if (refuse) {
                kit.refused |= REFUSED_RESET;
                break;
            }
            keep.magic = 0u;
            yf_reset_yaw(&keep.filter);
            kit.carry_flags |= FRAME_KIT_CMD_RESET_YAW;   /* so a replay can follow */
            break;
        case FRAME_CMD_RECALIBRATE:
            if (refuse) {
                kit.refused |= REFUSED_RECAL;
                break;
            }
            keep.magic = 0u;
            yf_recalibrate(&keep.filter);
            kit.carry_flags |= FRAME_KIT_CMD_RECAL;
            break;
        case FRAME_CMD_PING:
            kit.ping_pending = 1u;          /* sent below, or when the ring has room */
            break;
        default:
            break;
        }
    }
    /* A command's bytes can arrive in pieces (a Bluetooth module forwards its radio
     * packets with gaps of tens of ms), so a frame begun is kept across a few ticks
     * without a byte; after KIT_RX_GAP_TICKS of them it was cut off by the line and can
     * never complete: start over, so that it does not swallow the next command as its
     * payload. */
    /* The ping reply (94 bytes) is the longest frame: queued only when the ring has room
     * for all of it, so it is never dropped beside the tick's sample frame or an event
     * still in the ring; it follows the first tick that has the room. */
    /* At most one refusal of each command a tick, whatever was sent: the sample frames
     * keep their room (the line drains more than a sample frame a tick). */
    if ((kit.refused & REFUSED_RESET) != 0u) {
        send_refused(buf, FRAME_CMD_RESET_YAW);
    }
    if ((kit.refused & REFUSED_RECAL) != 0u) {
        send_refused(buf, FRAME_CMD_RECALIBRATE);
    }
    kit.refused = 0u;
    if (kit.ping_pending && uart_free() >= PING_FRAME_BYTES) {
        kit.ping_pending = 0u;
        send_version(buf);
    }
    if (received) {
        kit.rx_idle = 0u;
    } else if (kit.rx_idle < KIT_RX_GAP_TICKS) {
        kit.rx_idle++;
        if (kit.rx_idle == KIT_RX_GAP_TICKS) {
            frame_parser_init(&kit.rx);
        }
    }
}

/* One step's share of a span's encoder counts: the quotient (truncated toward zero),
 * and one count more in the remainder's direction while *rem is not used up, so the
 * first |remainder| steps take it and the shares add up to the total (docs/firmware.md,
 * "No rotation lost over a gap"). */
static int16_t span_share(int16_t quotient, int16_t *rem)
{
    if (*rem > 0) {
        (*rem)--;
        return (int16_t)(quotient + 1);
    }
    if (*rem < 0) {
        (*rem)++;
        return (int16_t)(quotient - 1);
    }
    return quotient;
}

/* Step the filter over all but the last of the m->span (>= 2) periods the sample covers:
 * the mean for each, the encoder increments of those periods (kit.gap_left/right)
 * shared out among the steps; the last step's shares are left in *dl, *dr. Not inlined:
 * kit_tick's common path (one period) stays as short as it was. */
static __attribute__((noinline)) void step_span(const mpu_sample_t *m, int16_t *dl,
                                                int16_t *dr)
{
    uint8_t n = m->span;
    int16_t ql = (int16_t)(*dl / (int16_t)n);
    int16_t qr = (int16_t)(*dr / (int16_t)n);
    int16_t rl = (int16_t)(*dl - ql * (int16_t)n);      /* |rl| < n, of dl's sign */
    int16_t rr = (int16_t)(*dr - qr * (int16_t)n);
    for (uint8_t i = 1u; i < n; i++) {
        yf_step(&keep.filter, m->gyro_z, span_share(ql, &rl), span_share(qr, &rr), m->temp,
                &keep.out);
    }
    *dl = span_share(ql, &rl);
    *dr = span_share(qr, &rr);
}

/* The work of one tick; ticks > 1 means whole periods were missed. */
static void kit_tick(uint8_t ticks, uint8_t *buf)
{
    frame_sample_t s;
    enc_delta_t d;
    mpu_sample_t m = { 0, 0, 0u, 1u };

    enc_take(&d);
    if ((uint8_t)(d.invalid_left | d.invalid_right) != 0u) {
        add_saturating(&kit.invalid[0], d.invalid_left);
        add_saturating(&kit.invalid[1], d.invalid_right);
        kit.enc_event = 1u;
    }
    memset(&s, 0, sizeof(s));
    s.kit_flags = kit.carry_flags;
    kit.carry_flags = 0u;
    if (ticks > 1u) {
        s.kit_flags |= FRAME_KIT_LOOP_OVERRUN;
        kit.seq += (uint8_t)(ticks - 1u);   /* the missed ticks keep their numbers */
    }
    if ((s.kit_flags & FRAME_KIT_BOOT) == 0u) {   /* a kept BOOT frame shows other counts */
        motion_update(d.left, d.right);
    }
    kit.gap_left = (int16_t)(uint16_t)((uint16_t)kit.gap_left + (uint16_t)d.left);
    kit.gap_right = (int16_t)(uint16_t)((uint16_t)kit.gap_right + (uint16_t)d.right);
    switch (mpu_tick(&kit.mpu, ticks, &m)) {
    case MPU_SAMPLE: {
        int16_t dl = kit.gap_left;      /* one period: this tick's increments */
        int16_t dr = kit.gap_right;
        keep.magic = 0u;
        if (m.span > 1u) {              /* after ticks without a sample: their periods */
            step_span(&m, &dl, &dr);
        }
        yf_step(&keep.filter, m.gyro_z, dl, dr, m.temp, &keep.out);
        keep.in[0] = m.gyro_z;
        keep.in[1] = m.temp;
        keep.in[2] = dl;
        keep.in[3] = dr;
        keep.sum = keep_sum();
        keep.magic = KEEP_MAGIC;
        kit.gap_left = 0;
        kit.gap_right = 0;
        s.gyro_z = m.gyro_z;
        s.temp = m.temp;
        if (m.clipped != 0u) {          /* beyond the range: the mean is short of the rate */
            add_saturating(&kit.clipped, m.clipped);
            kit.clip_event = 1u;
        }
        break;
    }
    case MPU_BUS_ERROR:
        s.kit_flags |= (uint8_t)(FRAME_KIT_I2C_ERROR | FRAME_KIT_NO_SAMPLE);
        break;
    default:                            /* starting, absent, or a reading not trusted */
        s.kit_flags |= FRAME_KIT_NO_SAMPLE;
        break;
    }
    if (mpu_pending(&kit.mpu) == 0u) {  /* no samples wait: these periods are lost */
        kit.gap_left = 0;
        kit.gap_right = 0;
    }
    if (!mpu_ready(&kit.mpu)) {
        s.kit_flags |= FRAME_KIT_SENSOR_MISSING;
    }
    if (mpu_recovering(&kit.mpu)) {     /* from a fault until a verified sample */
        s.kit_flags |= FRAME_KIT_SENSOR_REINIT;
    }
    s.seq = kit.seq++;
    s.d_left = d.left;
    s.d_right = d.right;
    if ((s.kit_flags & FRAME_KIT_BOOT) != 0u && kept) {
        /* The BOOT frame after a kept state repeats the last step (its frame may not have
         * left before the reset), so a replay can tell where the state comes from. */
        s.gyro_z = keep.in[0];
        s.temp = keep.in[1];
        s.d_left = keep.in[2];
        s.d_right = keep.in[3];
    }
    s.yaw_bam = keep.out.yaw_bam;
    s.bias_q = keep.out.bias_q;
    s.manoeuvre = keep.out.manoeuvre;
    s.filter_flags = keep.out.flags;
#ifdef YF_HAS_YAW_SD
    s.yaw_sd_q16 = keep.out.yaw_sd_q16;     /* the heading's 1-sigma: 4 bytes more */
    s.has_sd = 1u;
#endif
    (void)uart_write(buf, frame_encode_span(buf, &s, m.span));
    /* each event at most once per KIT_ENC_EVENT_TICKS */
    if (event_due(&kit.enc_event, &kit.event_wait)) {
        send_encoder_event(buf);
    }
    if (event_due(&kit.clip_event, &kit.clip_wait)) {
        send_clip_event(buf);
    }
    handle_commands(buf);
    /* The start-up calibration takes the gyro at rest: a wheel that turned in this tick
     * (more than a count of jitter) restarts it, after the step that took this tick's
     * sample, so the calibration starts with the next still tick. The next frame carries
     * CMD_RECAL, so a replay does the same. */
    if ((keep.out.flags & YF_FLAG_CALIBRATING) != 0u
        && ((uint16_t)(d.left + 1) > 2u || (uint16_t)(d.right + 1) > 2u)) {
        keep.magic = 0u;
        yf_recalibrate(&keep.filter);
        kit.carry_flags |= FRAME_KIT_CMD_RECAL;
    }
}

int main(void)
{
    uint8_t *buf = tx_frame;

    BUSY_DDR |= _BV(BUSY_BIT);
    uart_init();
    twi_init();
    enc_init();
    kept = keep_valid();
    if (!kept) {                        /* power-on (or no state to trust): start afresh */
        yf_init(&keep.filter);
        memset(&keep.out, 0, sizeof(keep.out));
        keep.magic = 0u;
    }
    efuse = boot_lock_fuse_bits_get(GET_EXTENDED_FUSE_BITS);    /* interrupts still off */
    mpu_init(&kit.mpu);
    frame_parser_init(&kit.rx);
    kit.carry_flags = FRAME_KIT_BOOT;
    timer_init();
    SMCR = (uint8_t)SLEEP_MODE_IDLE;    /* set_sleep_mode() without its int arithmetic */
    wdt_enable(KIT_WDT_TIMEOUT);
    sei();

    for (;;) {
        uint8_t ticks = wait_tick();
        BUSY_PORT |= _BV(BUSY_BIT);
        kit_tick(ticks, buf);
        wdt_reset();
        if (tick_pending != 0u) {       /* the next tick came before this one's work ended */
            kit.carry_flags |= FRAME_KIT_LOOP_OVERRUN;
        }
        BUSY_PORT &= (uint8_t)~_BV(BUSY_BIT);
    }
}
