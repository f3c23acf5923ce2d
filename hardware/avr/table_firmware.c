/* Rotary table firmware for an ATmega2560 at 16 MHz (Arduino Mega 2560 class).
 *
 * The control law of scancell's Python core (hardware/firmware.py, TableController)
 * in integer / fixed-point arithmetic:
 *   - 1 kHz Timer1 interrupt: encoder read (LS7366R 32-bit quadrature counter on SPI),
 *     filtered speed, trapezoid reference (re-plannable mid-motion), velocity PID with
 *     two gain sets (ramping / cruising), model feedforward, position correction,
 *     anti-windup, stop window + settle timeout; 8-bit PWM + direction to an H-bridge.
 *   - INT4 (probe sync trigger, rising edge): latch the counter.
 *   - USART0: the table protocol v2 (docs/protocol.md), interrupt-driven RX / TX rings.
 * All numbers come from table_params.h, generated from TableParams.
 * Units: counts, ticks (1 ms), millidegrees; QNN = NN fraction bits.
 *
 * Pin map (Arduino Mega name in brackets):
 *   PB4 OC2A [D10]  PWM to the H-bridge enable / PWM input (31.4 kHz phase-correct)
 *   PA0      [D22]  direction to the H-bridge (1 = negative)
 *   PB0 /SS  [D53]  LS7366R /CS      PB1 SCK [D52]  PB2 MOSI [D51]  PB3 MISO [D50]
 *   PE4 INT4 [D2]   probe sync trigger (rising edge)
 *   PE0/PE1  [D0/D1] USART0 RX/TX (the USB serial of the board)
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "table_params.h"

#define Q16 65536L
#define Q24 16777216L

/* ------------------------------------------------------------------ encoder chip */

#define LS_CLR_CNTR 0x20
#define LS_RD_CNTR 0x60
#define LS_WR_MDR0 0x88
#define LS_WR_MDR1 0x90
#define MDR0_X4_FREE 0x03 /* x4 quadrature, free-running, no index, filter /1 */
#define MDR1_4BYTE 0x00   /* 4-byte counter, counting enabled, no flags */

#define ALWAYS_INLINE static inline __attribute__((always_inline))

ALWAYS_INLINE uint8_t spi_xfer(uint8_t b) {
    SPDR = b;
    while (!(SPSR & _BV(SPIF))) {
    }
    return SPDR;
}

ALWAYS_INLINE void cs_low(void) { PORTB &= (uint8_t)~_BV(PB0); }
ALWAYS_INLINE void cs_high(void) { PORTB |= _BV(PB0); }

/* The whole 32-bit counter, atomically (no ISR may interleave an SPI transfer). */
static int32_t encoder_read(void) {
    uint8_t sreg = SREG;
    cli();
    cs_low();
    spi_xfer(LS_RD_CNTR);
    uint32_t v = spi_xfer(0);
    v = (v << 8) | spi_xfer(0);
    v = (v << 8) | spi_xfer(0);
    v = (v << 8) | spi_xfer(0);
    cs_high();
    SREG = sreg;
    return (int32_t)v;
}

static void encoder_init(void) {
    cs_low(); spi_xfer(LS_WR_MDR0); spi_xfer(MDR0_X4_FREE); cs_high();
    cs_low(); spi_xfer(LS_WR_MDR1); spi_xfer(MDR1_4BYTE); cs_high();
    cs_low(); spi_xfer(LS_CLR_CNTR); cs_high();
}

/* ------------------------------------------------------------------- profile */

#define MAX_SEG 6
#define N_FRESH 4 /* reference precomputed for the first ticks of a new plan */
typedef struct {
    int64_t t_q16; /* segment start, ticks since the profile's base tick */
    int64_t x_q24; /* reference at the start, counts */
    int32_t v_q16; /* counts/tick */
    int32_t a_q24; /* counts/tick^2, even */
    uint32_t k_first; /* first tick in the segment: ceil(t), >= 1 */
    int64_t x_first, v_first; /* the reference at that tick (Q24), precomputed */
} seg_t;

typedef struct {
    seg_t seg[MAX_SEG];
    int64_t x_fresh[N_FRESH], v_fresh[N_FRESH]; /* reference at tau = 1..N_FRESH */
    uint8_t seg_fresh[N_FRESH];                  /* and its segment */
    uint8_t n;
    uint8_t from_rest; /* planned from the measured position: reset the PID memory */
    uint32_t base_tick; /* g_ticks when the start state was sampled */
    int64_t x0_q24, v0_q24; /* that start state */
} profile_t;

static profile_t g_prof[2];
static volatile uint8_t g_active = 0;
static volatile uint8_t g_next = 0xFF; /* profile buffer waiting to be started */

/* ------------------------------------------------------- loop state (ISR-owned) */

volatile int32_t g_counts;     /* last tick's counter */
volatile int32_t g_speed_q16;  /* filtered speed, counts/tick */
volatile uint8_t g_moving;
volatile uint32_t g_ticks;
volatile int64_t g_xref_q24;
volatile int64_t g_vref_q24;
volatile int32_t g_aref_q24;
volatile int32_t g_iterm_q24;
volatile int32_t g_dfilt_q16;
volatile int32_t g_eprev_q16;
volatile uint16_t g_settle;
volatile uint8_t g_seg;
volatile int16_t g_pwm; /* signed duty, -255..255 */
volatile int32_t g_latched;
volatile uint32_t g_triggers;
volatile uint32_t g_motions;      /* profiles started */
volatile uint32_t g_motion_base;  /* base tick of the last profile started */
/* Diagnostics (read by the simulation harness and the bench). */
volatile uint16_t g_isr_cycles_max;
volatile uint16_t g_isr_cycles_last;
volatile uint32_t g_isr_overruns;
static volatile uint8_t g_in_tick;

/* ------------------------------------------------------------------ protocol state */

volatile int32_t g_target_mdeg;  /* last P/R target (R adds to it) */
volatile int32_t g_speed_mdeg = DEFAULT_SPEED_MDEG;
volatile int32_t g_accel_mdeg = DEFAULT_ACCEL_MDEG;
volatile uint32_t g_lines;         /* lines answered */
volatile uint32_t g_rx_dropped;    /* bytes lost to a full RX ring */
volatile uint32_t g_tx_dropped;    /* whole replies dropped: TX ring full */

/* ------------------------------------------------------------------ arithmetic */

/* avr-gcc shifts 64-bit integers bit by bit in a libgcc loop; the shifts by whole
 * bytes here are byte moves instead (little-endian, two's complement: floor). */
typedef union {
    int64_t q;
    uint8_t b[8];
} q64_t;

ALWAYS_INLINE int32_t sar8_32(int64_t v) { /* (int32) (v >> 8) */
    q64_t u = {v};
    int32_t r;
    memcpy(&r, u.b + 1, 4);
    return r;
}

ALWAYS_INLINE int32_t sar16_32(int64_t v) {
    q64_t u = {v};
    int32_t r;
    memcpy(&r, u.b + 2, 4);
    return r;
}

ALWAYS_INLINE int32_t sar24_32(int64_t v) {
    q64_t u = {v};
    int32_t r;
    memcpy(&r, u.b + 3, 4);
    return r;
}

ALWAYS_INLINE int64_t sar8_64(int64_t v) {
    q64_t u = {v}, r;
    memcpy(r.b, u.b + 1, 7);
    r.b[7] = (u.b[7] & 0x80) ? 0xFF : 0;
    return r.q;
}

ALWAYS_INLINE int64_t sar16_64(int64_t v) {
    q64_t u = {v}, r;
    memcpy(r.b, u.b + 2, 6);
    r.b[6] = r.b[7] = (u.b[7] & 0x80) ? 0xFF : 0;
    return r.q;
}

ALWAYS_INLINE int64_t q24_of_counts(int32_t c) { /* (int64) c << 24 */
    q64_t r;
    r.b[0] = r.b[1] = r.b[2] = 0;
    memcpy(r.b + 3, &c, 4);
    r.b[7] = c < 0 ? 0xFF : 0;
    return r.q;
}

/* (a * g) >> 16, rounded, for any int32 a, g whose result fits int32:
 * four 16 x 16 hardware products summed modulo 2^32 (exact when the result fits).
 * libgcc's 32 x 32 -> 64 multiply goes through a general 64-bit multiply, ~3x slower. */
ALWAYS_INLINE int32_t mul_q16(int32_t a, int32_t g) {
    int16_t ah = (int16_t)(a >> 16), gh = (int16_t)(g >> 16);
    uint16_t al = (uint16_t)a, gl = (uint16_t)g;
    uint32_t r = (uint32_t)((int32_t)ah * gh) << 16;
    r += (uint32_t)((int32_t)ah * (int32_t)gl);
    r += (uint32_t)((int32_t)al * (int32_t)gh);
    r += ((uint32_t)al * gl + 0x8000UL) >> 16;
    return (int32_t)r;
}

/* Multiplication by a constant gain G >= 0 (< 2^23), as (a * G) >> 16 rounded: G is
 * split at compile time into a 15-bit mantissa and a shift, G ~ GM * 2^GS (relative
 * error < 2^-15, the Q24 gains' own resolution), so the product is two 16 x 16
 * hardware multiplications (a's halves by GM) instead of four. */
#define GAIN_S(g) ((g) < 32767L ? 0 : (g) < 65534L ? 1 : (g) < 131068L ? 2 : (g) < 262136L ? 3 : \
                   (g) < 524272L ? 4 : (g) < 1048544L ? 5 : (g) < 2097088L ? 6 : (g) < 4194176L ? 7 : 8)
#define GAIN_M(g) ((int16_t)(((g) + ((1L << GAIN_S(g)) >> 1)) >> GAIN_S(g)))
#define MULG(a, g) mul_gain((a), GAIN_M(g), GAIN_S(g))

ALWAYS_INLINE int32_t mul_gain(int32_t a, int16_t m, uint8_t s) {
    int16_t ah = (int16_t)(a >> 16);
    uint16_t al = (uint16_t)a;
    int32_t hi = (int32_t)ah * m;
    uint32_t lo = (uint32_t)al * (uint16_t)m;
    /* (hi 2^16 + lo) / 2^(16-s) = hi 2^s + lo / 2^(16-s), exactly; rounded on lo. */
    return (int32_t)(((uint32_t)hi << s) + ((lo + (1UL << (15 - s))) >> (16 - s)));
}

static inline int32_t clamp32(int64_t v, int32_t lim) {
    if (v > lim) return lim;
    if (v < -lim) return -lim;
    return (int32_t)v;
}

ALWAYS_INLINE int64_t shl8_64(int32_t v) { /* (int64) v << 8 */
    q64_t r;
    r.b[0] = 0;
    memcpy(r.b + 1, &v, 4);
    r.b[5] = r.b[6] = r.b[7] = v < 0 ? 0xFF : 0;
    return r.q;
}

/* Reference of segment s at dtau_q16 ticks after its start (dtau < 4 ticks: a
 * segment boundary inside the last tick, or a plan that started a tick or two late):
 * 32-bit products only, Q16 / Q24 intermediates (2^-16 count). */
static void seg_eval(const seg_t *s, uint32_t dtau_q16, int64_t *x, int64_t *v) {
    int32_t dt = (int32_t)dtau_q16;
    int32_t dt2_q16 = mul_q16(dt, dt);
    *x = s->x_q24 + shl8_64(mul_q16(s->v_q16, dt)) + (int64_t)(mul_q16(s->a_q24, dt2_q16) >> 1);
    *v = shl8_64(s->v_q16) + mul_q16(s->a_q24, dt);
}

static inline void set_pwm(int16_t duty) {
    uint8_t mag;
    if (duty < 0) {
        PORTA |= _BV(PA0);
        mag = (uint8_t)(-duty);
    } else {
        if (duty > 0) PORTA &= (uint8_t)~_BV(PA0);
        mag = (uint8_t)duty;
    }
    OCR2A = mag;
    g_pwm = duty;
}

static void stop_motion(int32_t counts) {
    g_moving = 0;
    set_pwm(0);
    g_iterm_q24 = 0;
    g_dfilt_q16 = 0;
    g_eprev_q16 = 0;
    g_vref_q24 = 0;
    g_aref_q24 = 0;
    g_xref_q24 = q24_of_counts(counts);
}

/* ------------------------------------------------------------ the control tick */

ISR(TIMER1_COMPA_vect, ISR_NOBLOCK) {
    if (g_in_tick) { /* a tick longer than the period: count it, never nest */
        g_isr_overruns++;
        return;
    }
    g_in_tick = 1;
    int32_t counts = encoder_read();
    int32_t diff = clamp32((int64_t)counts - g_counts, 20000);
    g_speed_q16 += MULG((diff << 16) - g_speed_q16, ALPHA_V_Q16);
    g_counts = counts;
    uint32_t ticks = ++g_ticks;

    uint8_t fresh = 0;
    if (g_next != 0xFF) { /* start the profile the command handler planned */
        g_active = g_next;
        g_next = 0xFF;
        if (g_prof[g_active].from_rest) {
            g_iterm_q24 = 0;
            g_dfilt_q16 = 0;
            g_eprev_q16 = 0;
        }
        g_seg = 0;
        g_settle = 0;
        g_moving = 1;
        g_motions++;
        g_motion_base = g_prof[g_active].base_tick;
        fresh = 1;
    }
    if (!g_moving) {
        set_pwm(0);
        goto done;
    }
    {
        const profile_t *p = &g_prof[g_active];
        uint32_t tau = ticks - p->base_tick;
        uint8_t i = g_seg, last = p->n - 1;
        int64_t xr, vr;
        if (fresh && tau >= 1 && tau <= N_FRESH) { /* a new plan: its first ticks precomputed */
            i = p->seg_fresh[tau - 1];
            xr = p->x_fresh[tau - 1];
            vr = p->v_fresh[tau - 1];
        } else {
            uint8_t moved = fresh;
            while (i < last && tau >= p->seg[i + 1].k_first) {
                i++;
                moved = 1;
            }
            if (!moved) { /* exact discrete integration of x + v t + a t^2 / 2 */
                int32_t a = p->seg[i].a_q24;
                vr = g_vref_q24;
                xr = g_xref_q24 + vr + (a >> 1);
                vr += a;
            } else if (tau == p->seg[i].k_first) { /* entered a segment: precomputed */
                xr = p->seg[i].x_first;
                vr = p->seg[i].v_first;
            } else { /* a plan started late (never seen in the tests): evaluate */
                seg_eval(&p->seg[i], (uint32_t)(((int64_t)tau << 16) - p->seg[i].t_q16), &xr, &vr);
            }
        }
        g_seg = i;
        int32_t ar = p->seg[i].a_q24;
        g_xref_q24 = xr;
        g_vref_q24 = vr;
        g_aref_q24 = ar;
        int64_t x_q24 = q24_of_counts(counts);
        if (i == last) { /* profile done: stop on target and still, or on timeout */
            int64_t off = x_q24 - p->seg[last].x_q24;
            if (off < 0) off = -off;
            int32_t sp = g_speed_q16 < 0 ? -g_speed_q16 : g_speed_q16;
            if ((off <= STOP_WINDOW_Q24 && sp <= STOP_SPEED_Q16) || g_settle >= SETTLE_TICKS) {
                stop_motion(counts);
                goto done;
            }
            g_settle++;
        }
        int32_t vr16 = sar8_32(vr + (1L << 7));
        int64_t dx = xr - x_q24; /* Q24; as Q8 below, clamped at 2^20 counts (384 deg) */
        if (dx > (1LL << 44)) dx = 1LL << 44;
        else if (dx < -(1LL << 44)) dx = -(1LL << 44);
        int32_t e = vr16 + MULG(sar16_32(dx), KPOS_Q24) - g_speed_q16;
        g_dfilt_q16 += MULG((e - g_eprev_q16) - g_dfilt_q16, ALPHA_D_Q16);
        g_eprev_q16 = e;
        int32_t u, di;
        if (ar != 0) { /* ramping gain set */
            u = MULG(e, RAMP_KP_Q24) + MULG(g_dfilt_q16, RAMP_KD_Q24);
            di = MULG(e, RAMP_KI_Q24);
        } else { /* cruising gain set */
            u = MULG(e, CRUISE_KP_Q24) + MULG(g_dfilt_q16, CRUISE_KD_Q24);
            di = MULG(e, CRUISE_KI_Q24);
        }
        if (vr != 0) {
            u += MULG(vr16, FF_V_Q24) + (vr > 0 ? FF_C_Q24 : -FF_C_Q24) + MULG(ar >> 8, FF_A_Q24);
        }
        int32_t inew = g_iterm_q24 + di;
        if (inew > ILIM_Q24) inew = ILIM_Q24;
        else if (inew < -ILIM_Q24) inew = -ILIM_Q24;
        int32_t un = u + inew;
        if ((un >= -Q24 && un <= Q24) || (un > Q24 && e < 0) || (un < -Q24 && e > 0)) g_iterm_q24 = inew;
        u += g_iterm_q24;
        if (u > Q24) u = Q24;
        else if (u < -Q24) u = -Q24;
        int32_t mag = u < 0 ? -u : u;
        int16_t pwm = (int16_t)(((uint32_t)mag * PWM_STEPS + (1UL << 23)) >> 24);
        set_pwm(u < 0 ? -pwm : pwm);
    }
done:;
    uint16_t c = TCNT1; /* cycles since the compare match: latency + this tick */
    g_isr_cycles_last = c;
    if (c > g_isr_cycles_max) g_isr_cycles_max = c;
    g_in_tick = 0;
}

/* Probe sync trigger: latch the counter (a few microseconds after the edge). */
ISR(INT4_vect) {
    g_latched = encoder_read();
    g_triggers++;
}

/* -------------------------------------------------------------------- UART rings */

#define RX_SIZE 256 /* uint8_t indices wrap by themselves */
#define TX_SIZE 256
static volatile uint8_t rx_buf[RX_SIZE], tx_buf[TX_SIZE];
static volatile uint8_t rx_head, rx_tail, tx_head, tx_tail;

ISR(USART0_RX_vect) {
    uint8_t b = UDR0;
    uint8_t h = (uint8_t)(rx_head + 1);
    if (h == rx_tail) {
        g_rx_dropped++;
        return;
    }
    rx_buf[rx_head] = b;
    rx_head = h;
}

ISR(USART0_UDRE_vect) {
    if (tx_tail == tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)(tx_tail + 1);
}

/* Queue a whole reply or nothing (a partial reply would corrupt the next one). */
static void send_reply(const char *s, uint8_t n) {
    uint8_t used = (uint8_t)(tx_head - tx_tail);
    if ((uint16_t)(TX_SIZE - 1 - used) < (uint16_t)n) {
        g_tx_dropped++;
        return;
    }
    uint8_t h = tx_head;
    for (uint8_t i = 0; i < n; i++) {
        tx_buf[h] = (uint8_t)s[i];
        h = (uint8_t)(h + 1);
    }
    tx_head = h;
    UCSR0B |= _BV(UDRIE0);
}

/* ------------------------------------------------------------------ replies */

static char *put_uint(char *p, uint32_t v) { /* avr-libc's ultoa: no 32-bit division loop */
    ultoa(v, p, 10);
    while (*p) p++;
    return p;
}

/* letter, payload (NUL-terminated), tag (< 0: none), CR. */
static void reply(char letter, const char *payload, int16_t tag) {
    char out[24];
    char *p = out;
    *p++ = letter;
    while (*payload) *p++ = *payload++;
    if (tag >= 0) {
        *p++ = '#';
        p = put_uint(p, (uint16_t)tag);
    }
    *p++ = '\r';
    send_reply(out, (uint8_t)(p - out));
    g_lines++;
}

static void reply_error(char letter, uint8_t code, int16_t tag) {
    char e[3] = {'E', (char)('0' + code), 0};
    reply(letter, e, tag);
}

/* Counts -> millidegrees, rounded half away from zero, by the exact ratio in 32-bit
 * pieces: |c| = q * CPM_NUM + r, mdeg = q * CPM_DEN + round(r * CPM_DEN / CPM_NUM). */
static int32_t counts_to_mdeg(int32_t c) {
    uint32_t u = c < 0 ? -(uint32_t)c : (uint32_t)c;
    uint32_t q = u / (uint32_t)CPM_NUM, r = u % (uint32_t)CPM_NUM;
    int32_t m = (int32_t)(q * (uint32_t)CPM_DEN + (r * (uint32_t)CPM_DEN + (uint32_t)CPM_NUM / 2) / (uint32_t)CPM_NUM);
    return c < 0 ? -m : m;
}

static void reply_position(char letter, int32_t counts, int16_t tag) {
    char text[16];
    char *p = text;
    int32_t m = counts_to_mdeg(counts);
    if (m < 0) {
        *p++ = '-';
        m = -m;
    }
    p = put_uint(p, (uint32_t)m / 1000);
    *p++ = '.';
    uint16_t f = (uint16_t)((uint32_t)m % 1000);
    *p++ = (char)('0' + f / 100);
    *p++ = (char)('0' + (f / 10) % 10);
    *p++ = (char)('0' + f % 10);
    *p = 0;
    reply(letter, text, tag);
}

/* -------------------------------------------------------------------- planner */

static uint8_t seg_n;
static float plan_t[MAX_SEG], seg_x[MAX_SEG], seg_v[MAX_SEG], seg_a[MAX_SEG];

static void seg_add(float t, float x, float v, float a) {
    plan_t[seg_n] = t;
    seg_x[seg_n] = x;
    seg_v[seg_n] = v;
    seg_a[seg_n] = a;
    seg_n++;
}

/* Time-optimal trapezoid from (0, v0) to rest at d (counts, ticks; relative to the
 * start), |v| <= vmax, |a| = amax or 0, speed continuous: the Python core's
 * plan_trapezoid, in single precision relative to the start point. */
static void plan_trapezoid(float d0, float v0, float vmax, float amax) {
    float ia = 1.0f / amax, ia2 = 0.5f * ia; /* the one division by amax */
    float t = 0.0f, x = 0.0f, v = v0, d = d0;
    float stop = v * fabsf(v) * ia2;
    seg_n = 0;
    if (v != 0.0f && (v * d < 0.0f || fabsf(stop) >= fabsf(d))) {
        seg_add(t, x, v, v > 0.0f ? -amax : amax);
        t += fabsf(v) * ia;
        x += stop;
        v = 0.0f;
        d = d0 - x;
    }
    if (d != 0.0f) {
        float s = d > 0.0f ? 1.0f : -1.0f;
        float dist = fabsf(d), u = s * v;
        if (u > vmax) {
            float dd = (u * u - vmax * vmax) * ia2;
            seg_add(t, x, v, -s * amax);
            t += (u - vmax) * ia;
            x += s * dd;
            dist -= dd;
            u = vmax;
        }
        float q = amax * dist + 0.5f * u * u;
        float vp = sqrtf(q > 0.0f ? q : 0.0f);
        if (vp > vmax) vp = vmax;
        if (vp < u) vp = u;
        if (vp > u) {
            seg_add(t, x, s * u, s * amax);
            t += (vp - u) * ia;
            x += s * (vp * vp - u * u) * ia2;
        }
        float cruise = dist - (vp * vp - u * u) * ia2 - vp * vp * ia2;
        if (cruise > 0.0f && vp > 0.0f) {
            seg_add(t, x, s * vp, 0.0f);
            t += cruise / vp;
            x += s * cruise;
        }
        if (vp > 0.0f) {
            seg_add(t, x, s * vp, -s * amax);
            t += vp * ia;
        }
    }
    seg_add(t, d0, 0.0f, 0.0f);
}

static int64_t mdeg_to_q24(int32_t mdeg) { /* mdeg * CPM_NUM / CPM_DEN counts, Q24 */
    int64_t n = (int64_t)(mdeg < 0 ? -mdeg : mdeg) * CPM_Q32; /* CPM in Q32: < 0.01 count off */
    int64_t q = sar8_64(n + 128);
    return mdeg < 0 ? -q : q;
}

static void start_motion(int32_t target_mdeg) {
    int64_t x0, v0;
    uint32_t base;
    uint8_t buf, from_rest;
    uint8_t sreg = SREG;
    cli();
    if (g_next != 0xFF) {
        /* A plan made since the last tick has not started: replace it, from the same
         * start state (as the Python core: both commands arrived between two ticks). */
        buf = g_next;
        g_next = 0xFF;
        x0 = g_prof[buf].x0_q24;
        v0 = g_prof[buf].v0_q24;
        base = g_prof[buf].base_tick;
        from_rest = g_prof[buf].from_rest;
    } else {
        from_rest = !g_moving;
        x0 = from_rest ? q24_of_counts(g_counts) : g_xref_q24;
        v0 = from_rest ? 0 : g_vref_q24;
        base = g_ticks;
        buf = (uint8_t)(g_active ^ 1);
    }
    SREG = sreg;

    int64_t target = mdeg_to_q24(target_mdeg);
    plan_trapezoid((float)(target - x0) * (1.0f / Q24), (float)v0 * (1.0f / Q24),
                   (float)g_speed_mdeg * SPEED_PER_MDEG, (float)g_accel_mdeg * ACCEL_PER_MDEG);
    profile_t *p = &g_prof[buf];
    for (uint8_t i = 0; i < seg_n; i++) {
        seg_t *s = &p->seg[i];
        s->t_q16 = (int64_t)(plan_t[i] * 65536.0f + 0.5f);
        s->x_q24 = x0 + (int64_t)(seg_x[i] * (float)Q24);
        s->v_q16 = (int32_t)lroundf(seg_v[i] * 65536.0f);
        s->a_q24 = 2 * (int32_t)lroundf(seg_a[i] * (float)(Q24 / 2));
    }
    p->seg[seg_n - 1].x_q24 = target;
    /* The reference where the ISR would otherwise evaluate a segment anew: the first
     * tick of each segment, and the first N_FRESH ticks of the plan. */
    for (uint8_t i = 0; i < seg_n; i++) {
        seg_t *s = &p->seg[i];
        uint32_t k = (uint32_t)((s->t_q16 + 0xFFFF) >> 16);
        s->k_first = k < 1 ? 1 : k;
        seg_eval(s, (uint32_t)(((int64_t)s->k_first << 16) - s->t_q16), &s->x_first, &s->v_first);
    }
    for (uint8_t k = 1, j = 0; k <= N_FRESH; k++) {
        while (j + 1 < seg_n && ((int64_t)k << 16) >= p->seg[j + 1].t_q16) j++;
        p->seg_fresh[k - 1] = j;
        seg_eval(&p->seg[j], (uint32_t)(((int64_t)k << 16) - p->seg[j].t_q16), &p->x_fresh[k - 1], &p->v_fresh[k - 1]);
    }
    p->n = seg_n;
    p->from_rest = from_rest;
    p->base_tick = base;
    p->x0_q24 = x0;
    p->v0_q24 = v0;
    g_target_mdeg = target_mdeg;
    g_next = buf; /* the ISR starts it at the next tick */
}

/* --------------------------------------------------------------- line handling */

static uint8_t is_digit(uint8_t c) { return c >= '0' && c <= '9'; }

/* number = [+-] (digits ["." [frac]] | "." frac), frac 1..3 digits -> millidegrees.
 * Returns 0 ok, 2 malformed; *big = 1 when the magnitude exceeds any limit. */
static uint8_t parse_number(const uint8_t *s, uint8_t n, int32_t *out) {
    uint8_t i = 0, neg = 0, nint = 0, nfrac = 0, big = 0;
    uint32_t ip = 0;
    uint16_t fp = 0;
    if (i < n && (s[i] == '+' || s[i] == '-')) neg = s[i++] == '-';
    while (i < n && is_digit(s[i])) {
        if (ip > 100000000UL) big = 1;
        else ip = ip * 10 + (s[i] - '0');
        i++;
        nint++;
    }
    if (i < n && s[i] == '.') {
        i++;
        while (i < n && is_digit(s[i])) {
            if (nfrac >= 3) return 2;
            fp = (uint16_t)(fp * 10 + (s[i] - '0'));
            i++;
            nfrac++;
        }
        if (nint == 0 && nfrac == 0) return 2;
    } else if (nint == 0) {
        return 2;
    }
    if (i != n) return 2;
    while (nfrac < 3) {
        fp = (uint16_t)(fp * 10);
        nfrac++;
    }
    if (big || ip > 1000000000UL / 1000) {
        *out = neg ? -0x7FFFFFFFL : 0x7FFFFFFFL; /* beyond every limit: E3 */
        return 0;
    }
    int32_t v = (int32_t)(ip * 1000UL + fp);
    *out = neg ? -v : v;
    return 0;
}

static uint8_t valid_op(uint8_t c) {
    return c == 'H' || c == 'L' || c == 'P' || c == 'R' || c == 'S' || c == 'A';
}

static void handle_line(const uint8_t *line, uint8_t n) {
    uint8_t op = line[0];
    uint8_t opv = valid_op(op);
    int16_t tag = -1;
    int8_t hash = -1;
    for (uint8_t i = 0; i < n; i++)
        if (line[i] == '#') hash = (int8_t)i;
    if (hash >= 0) {
        uint8_t nd = (uint8_t)(n - hash - 1);
        uint16_t v = 0;
        uint8_t ok = nd >= 1 && nd <= 3;
        for (uint8_t i = (uint8_t)(hash + 1); ok && i < n; i++) {
            if (!is_digit(line[i])) ok = 0;
            else v = (uint16_t)(v * 10 + (line[i] - '0'));
        }
        if (!ok || v > 255) {
            reply_error(opv ? (char)op : '?', 2, -1);
            return;
        }
        tag = (int16_t)v;
        n = (uint8_t)hash;
    }
    if (!opv || n == 0) {
        reply_error('?', 1, tag);
        return;
    }
    if (op == 'H' || op == 'L') {
        if (n != 1) {
            reply_error((char)op, 2, tag);
            return;
        }
        int32_t c;
        if (op == 'H') {
            c = encoder_read();
        } else {
            uint8_t sreg = SREG;
            cli();
            c = g_latched;
            SREG = sreg;
        }
        reply_position((char)op, c, tag);
        return;
    }
    int32_t v;
    if (parse_number(line + 1, (uint8_t)(n - 1), &v)) {
        reply_error((char)op, 2, tag);
        return;
    }
    int32_t target;
    switch (op) {
    case 'S':
        if (v <= 0 || v > MAX_SPEED_MDEG) break;
        g_speed_mdeg = v;
        reply((char)op, "K", tag);
        return;
    case 'A':
        if (v <= 0 || v > MAX_ACCEL_MDEG) break;
        g_accel_mdeg = v;
        reply((char)op, "K", tag);
        return;
    case 'P':
    case 'R': {
        int64_t t = op == 'P' ? (int64_t)v : (int64_t)g_target_mdeg + v; /* R: only the sum counts */
        if (t > MAX_POSITION_MDEG || t < -MAX_POSITION_MDEG) break;
        target = (int32_t)t;
        start_motion(target);
        reply((char)op, "K", tag);
        return;
    }
    }
    reply_error((char)op, 3, tag);
}

/* ------------------------------------------------------------------------ main */

static void hw_init(void) {
    /* H-bridge: PWM on OC2A (PB4), direction on PA0; both low at power-up. */
    DDRA |= _BV(PA0);
    PORTA &= (uint8_t)~_BV(PA0);
    DDRB |= _BV(PB4);
    OCR2A = 0;
    TCCR2A = _BV(COM2A1) | _BV(WGM20); /* phase-correct 8-bit PWM: duty = OCR2A / 255 */
    TCCR2B = _BV(CS20);                /* no prescaler: 31.4 kHz */
    /* SPI master, mode 0, fosc/2 (the LS7366R takes up to 10 MHz...ish at 5 V). */
    PORTB |= _BV(PB0);
    DDRB |= _BV(PB0) | _BV(PB1) | _BV(PB2);
    SPCR = _BV(SPE) | _BV(MSTR);
    SPSR = _BV(SPI2X);
    encoder_init();
    /* Control tick: Timer1 CTC, no prescaler, TICK_CYCLES per tick. */
    OCR1A = (uint16_t)(TICK_CYCLES - 1);
    TCCR1A = 0;
    TCCR1B = _BV(WGM12) | _BV(CS10);
    TIMSK1 = _BV(OCIE1A);
    /* Probe trigger: INT4 on the rising edge. */
    EICRB = (EICRB & (uint8_t)~(_BV(ISC41) | _BV(ISC40))) | _BV(ISC41) | _BV(ISC40);
    EIMSK |= _BV(INT4);
    /* USART0: BAUD 8N1, double speed. */
    UCSR0A = _BV(U2X0); /* before UBRR: simavr 1.6 takes U2X when UBRR is written */
    UBRR0H = (uint8_t)(UBRR_U2X >> 8);
    UBRR0L = (uint8_t)UBRR_U2X;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

int main(void) {
    static uint8_t line[MAX_LINE];
    uint8_t len = 0, overflow = 0;
    hw_init();
    g_counts = encoder_read();
    g_latched = g_counts;
    g_xref_q24 = (int64_t)g_counts << 24;
    g_target_mdeg = counts_to_mdeg(g_counts);
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();
    for (;;) {
        cli();
        if (rx_head == rx_tail) { /* nothing to do: sleep until an interrupt */
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
            continue;
        }
        uint8_t b = rx_buf[rx_tail];
        rx_tail = (uint8_t)(rx_tail + 1);
        sei();
        if (b == '\r' || b == '\n') {
            if (overflow) reply_error('?', 4, -1);
            else if (len && b == '\n') reply_error('?', 5, -1);
            else if (len) handle_line(line, len);
            len = 0;
            overflow = 0;
        } else if (!overflow) {
            if (len == MAX_LINE) overflow = 1;
            else line[len++] = b;
        }
    }
}
