/* simavr harness for the table firmware: a shared library driven from Python
 * (scancell.hardware.avr_table, through ctypes).
 *
 * It loads the firmware ELF into a simulated ATmega2560 and models, at the level of
 * simavr's IRQs and I/O registers, what the board is wired to:
 *   - the LS7366R quadrature counter on SPI (/CS = PB0): the counter value at any AVR
 *     cycle is extrapolated from the physics' last sample (angle, speed); the physics
 *     itself stays in Python (hardware/plant.py, the one motor model);
 *   - the H-bridge inputs: every write of OCR2A (PWM) and PORTA (direction, PA0) is
 *     recorded with its cycle, so the physics can integrate the exact duty history;
 *   - the probe trigger on PE4 / INT4: pulses at given cycles;
 *   - USART0 at IRQ level: a host->AVR byte queue paced by simavr's own baud model
 *     (XON/XOFF from its RX FIFO), and an AVR->host byte queue.  No uart_pty thread,
 *     no /tmp symlink: the Python side makes its own pty.
 * simavr 1.6 clocks SPI at a fixed 100 us per byte; the real SPI runs at fosc/2, so
 * the harness takes over SPDR with the datasheet timing (8 bits x SPI clock).
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "avr_extint.h"
#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_core.h"
#include "sim_cycle_timers.h"
#include "sim_elf.h"
#include "sim_interrupts.h"
#include "sim_io.h"

/* ATmega2560 data addresses (avr-libc iom2560.h; identical on the ATmega328P). */
#define A_SPCR 0x4C
#define A_SPSR 0x4D
#define A_SPDR 0x4E
#define A_PORTA 0x22
#define A_OCR2A 0xB3
#define SPIF_BIT 0x80
#define SPI2X_BIT 0x01
#define VEC_TIMER1_COMPA 17 /* ATmega2560 TIMER1_COMPA_vect_num */

#define QCAP 65536
#define MAX_EVENTS 256
#define MAX_TRIG 1024

typedef struct {
    avr_t *avr;
    /* UART */
    uint8_t in[QCAP];
    uint32_t in_head, in_tail;
    uint8_t out[QCAP];
    uint32_t out_head, out_tail;
    uint64_t out_lost;
    int xoff;
    int in_flight; /* a byte is in simavr's RX FIFO, not yet read by the firmware */
    int pumping;
    avr_irq_t *uart_in;
    /* encoder chip */
    double enc_base;     /* counts (real) at enc_cycle */
    double enc_rate;     /* counts per cycle */
    uint64_t enc_cycle;
    int64_t enc_offset;  /* CLR_CNTR */
    int cs_low;
    int spi_first;
    uint8_t spi_cmd, spi_out[4], spi_idx, spi_rx, mdr0, mdr1;
    uint64_t spi_reads;
    /* H-bridge */
    uint8_t ocr, dir;
    uint64_t ev_cycle[MAX_EVENTS];
    int16_t ev_duty[MAX_EVENTS];
    int n_ev;
    uint64_t ev_lost;
    /* trigger pulses */
    uint64_t trig[MAX_TRIG];
    int n_trig;
    int trig_high;
    avr_irq_t *trig_pin;
    /* timer tick bookkeeping */
    uint64_t last_tick_cycle;
    uint64_t n_ticks_pending;
    int stop_on_tick;
    int stop_now;
} harness_t;

/* ------------------------------------------------------------------- UART */

static void uart_pump(harness_t *h) {
    if (h->pumping) return;
    h->pumping = 1;
    /* One byte at a time: simavr 1.6 paces a full FIFO at about half the baud rate;
     * fed one by one (the next when the firmware has read the last), bytes arrive
     * every byte time plus the RX interrupt's latency. */
    if (!h->xoff && !h->in_flight && h->in_tail != h->in_head) {
        uint8_t b = h->in[h->in_tail];
        h->in_tail = (h->in_tail + 1) % QCAP;
        h->in_flight = 1;
        avr_raise_irq(h->uart_in, b);
    }
    h->pumping = 0;
}

static void uart_out_cb(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    harness_t *h = param;
    uint32_t nh = (h->out_head + 1) % QCAP;
    if (nh == h->out_tail) {
        h->out_lost++;
        return;
    }
    h->out[h->out_head] = (uint8_t)value;
    h->out_head = nh;
}

static void uart_xon_cb(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)value;
    harness_t *h = param;
    h->xoff = 0;
    h->in_flight = 0;
    uart_pump(h);
}

static void uart_xoff_cb(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)value;
    harness_t *h = param;
    h->xoff = 1;
}

/* ----------------------------------------------------------- LS7366R on SPI */

static int64_t enc_now(harness_t *h) {
    double c = h->enc_base + h->enc_rate * (double)(h->avr->cycle - h->enc_cycle);
    return (int64_t)floor(c + 1e-9) - h->enc_offset;
}

static uint8_t chip_exchange(harness_t *h, uint8_t v) {
    if (!h->cs_low) return 0xFF; /* not selected: MISO floats high */
    if (h->spi_first) {
        h->spi_first = 0;
        h->spi_cmd = v;
        h->spi_idx = 0;
        uint8_t op = v & 0xC0, reg = v & 0x38;
        if (op == 0x40 && reg == 0x20) { /* RD CNTR: CNTR -> OTR, shifted out MSB first */
            uint32_t c = (uint32_t)enc_now(h);
            h->spi_out[0] = (uint8_t)(c >> 24);
            h->spi_out[1] = (uint8_t)(c >> 16);
            h->spi_out[2] = (uint8_t)(c >> 8);
            h->spi_out[3] = (uint8_t)c;
            h->spi_reads++;
        } else if (op == 0x00 && reg == 0x20) { /* CLR CNTR */
            h->enc_offset += enc_now(h);
        }
        return 0x00;
    }
    uint8_t op = h->spi_cmd & 0xC0, reg = h->spi_cmd & 0x38;
    if (op == 0x40 && reg == 0x20) return h->spi_idx < 4 ? h->spi_out[h->spi_idx++] : 0x00;
    if (op == 0x80 && reg == 0x08) h->mdr0 = v;
    if (op == 0x80 && reg == 0x10) h->mdr1 = v;
    return 0x00;
}

static avr_cycle_count_t spi_done(avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)when; (void)param;
    avr->data[A_SPSR] |= SPIF_BIT;
    return 0;
}

static void spdr_write(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param) {
    harness_t *h = param;
    static const uint16_t div[4] = {4, 16, 64, 128};
    avr->data[addr] = v;
    avr->data[A_SPSR] &= (uint8_t)~SPIF_BIT;
    if (!(avr->data[A_SPCR] & 0x40)) return; /* SPE off */
    uint16_t d = div[avr->data[A_SPCR] & 3];
    if (avr->data[A_SPSR] & SPI2X_BIT) d >>= 1;
    h->spi_rx = chip_exchange(h, v);
    avr_cycle_timer_register(avr, (avr_cycle_count_t)d * 8, spi_done, h);
}

static uint8_t spdr_read(avr_t *avr, avr_io_addr_t addr, void *param) {
    harness_t *h = param;
    (void)addr;
    avr->data[A_SPSR] &= (uint8_t)~SPIF_BIT;
    return h->spi_rx;
}

static void cs_cb(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    harness_t *h = param;
    int low = value == 0;
    if (low && !h->cs_low) h->spi_first = 1;
    h->cs_low = low;
}

/* -------------------------------------------------------------- H-bridge */

static void record_duty(harness_t *h) {
    int16_t duty = h->dir ? -(int16_t)h->ocr : (int16_t)h->ocr;
    if (h->n_ev > 0 && h->ev_duty[h->n_ev - 1] == duty) return;
    if (h->n_ev == MAX_EVENTS) { /* keep the newest: overwrite the last slot */
        h->ev_lost++;
        h->n_ev--;
    }
    h->ev_cycle[h->n_ev] = h->avr->cycle;
    h->ev_duty[h->n_ev] = duty;
    h->n_ev++;
}

static void ocr_write(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param) {
    (void)avr; (void)addr;
    harness_t *h = param;
    h->ocr = v;
    record_duty(h);
}

static void porta_write(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param) {
    (void)avr; (void)addr;
    harness_t *h = param;
    h->dir = v & 1;
    record_duty(h);
}

/* --------------------------------------------------------------- trigger */

static avr_cycle_count_t trig_cb(avr_t *avr, avr_cycle_count_t when, void *param) {
    harness_t *h = param;
    (void)when;
    if (h->trig_high) { /* end of a 10 us pulse */
        h->trig_high = 0;
        avr_raise_irq(h->trig_pin, 0);
    } else if (h->n_trig > 0) {
        h->trig_high = 1;
        avr_raise_irq(h->trig_pin, 1);
        memmove(h->trig, h->trig + 1, sizeof(uint64_t) * (size_t)(--h->n_trig));
        return avr->cycle + 160;
    }
    if (h->n_trig > 0) return h->trig[0] > avr->cycle ? h->trig[0] : avr->cycle + 1;
    return 0;
}

/* ------------------------------------------------------------- timer tick */

static void tick_pending_cb(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    harness_t *h = param;
    if (value) {
        h->last_tick_cycle = h->avr->cycle;
        h->n_ticks_pending++;
        if (h->stop_on_tick) h->stop_now = 1;
    }
}

static avr_cycle_count_t wake_cb(avr_t *avr, avr_cycle_count_t when, void *param) {
    (void)avr; (void)when; (void)param;
    return 0; /* only bounds a sleep jump to the window end */
}

static void no_sleep(avr_t *avr, avr_cycle_count_t how_long) {
    (void)avr; (void)how_long; /* pacing is the Python side's job */
}

/* ------------------------------------------------------------------- API */

harness_t *sc_new(const char *elf_path, const char *mcu) {
    elf_firmware_t fw;
    memset(&fw, 0, sizeof(fw));
    if (elf_read_firmware(elf_path, &fw) != 0) return NULL;
    avr_t *avr = avr_make_mcu_by_name(mcu);
    if (!avr) return NULL;
    avr_init(avr);
    avr->log = 0;
    avr->frequency = 16000000;
    fw.frequency = 16000000;
    avr_load_firmware(avr, &fw);
    avr->sleep = no_sleep;
    harness_t *h = calloc(1, sizeof(harness_t));
    h->avr = avr;
    uint32_t f = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &f);
    f &= ~(uint32_t)(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &f);
    h->uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out_cb, h);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon_cb, h);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff_cb, h);
    /* Take SPDR over from simavr's SPI model (see the file comment). */
    avr_io_addr_t a = AVR_DATA_TO_IO(A_SPDR);
    avr->io[a].w.c = spdr_write;
    avr->io[a].w.param = h;
    avr->io[a].r.c = spdr_read;
    avr->io[a].r.param = h;
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 0), cs_cb, h);
    h->cs_low = 0;
    avr_register_io_write(avr, A_OCR2A, ocr_write, h);
    avr_register_io_write(avr, A_PORTA, porta_write, h);
    h->trig_pin = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('E'), 4);
    avr_irq_register_notify(avr_get_interrupt_irq(avr, VEC_TIMER1_COMPA) + AVR_INT_IRQ_PENDING, tick_pending_cb, h);
    return h;
}

void sc_free(harness_t *h) {
    if (!h) return;
    avr_terminate(h->avr);
    free(h->avr);
    free(h);
}

uint64_t sc_cycle(harness_t *h) { return h->avr->cycle; }

/* Run until the cycle count reaches ``until`` (or, with stop_on_tick, until the
 * control timer's interrupt becomes pending).  Returns the simavr cpu state. */
int sc_run_until(harness_t *h, uint64_t until, int stop_on_tick) {
    avr_t *avr = h->avr;
    int state = avr->state;
    h->stop_on_tick = stop_on_tick;
    h->stop_now = 0;
    if (until > avr->cycle) avr_cycle_timer_register(avr, until - avr->cycle, wake_cb, h);
    while (avr->cycle < until && !h->stop_now) {
        uart_pump(h);
        state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) break;
    }
    uart_pump(h);
    return state;
}

/* Host -> AVR bytes (queued; delivered at the UART's baud rate). Returns bytes taken. */
int sc_uart_write(harness_t *h, const uint8_t *buf, int n) {
    int k = 0;
    for (; k < n; k++) {
        uint32_t nh = (h->in_head + 1) % QCAP;
        if (nh == h->in_tail) break;
        h->in[h->in_head] = buf[k];
        h->in_head = nh;
    }
    uart_pump(h);
    return k;
}

int sc_uart_pending(harness_t *h) { return (int)((h->in_head + QCAP - h->in_tail) % QCAP); }

/* AVR -> host bytes. */
int sc_uart_read(harness_t *h, uint8_t *buf, int max) {
    int k = 0;
    while (k < max && h->out_tail != h->out_head) {
        buf[k++] = h->out[h->out_tail];
        h->out_tail = (h->out_tail + 1) % QCAP;
    }
    return k;
}

/* The counter chip's count is base + rate * (cycle - at_cycle) (before CLR offset). */
void sc_set_encoder(harness_t *h, double base, double rate_per_cycle, uint64_t at_cycle) {
    h->enc_base = base;
    h->enc_rate = rate_per_cycle;
    h->enc_cycle = at_cycle;
}

/* Duty changes since the last call: cycles[i], duty[i] (-255..255). */
int sc_take_events(harness_t *h, uint64_t *cycles, int16_t *duty, int max) {
    int n = h->n_ev < max ? h->n_ev : max;
    memcpy(cycles, h->ev_cycle, sizeof(uint64_t) * (size_t)n);
    memcpy(duty, h->ev_duty, sizeof(int16_t) * (size_t)n);
    h->n_ev = 0;
    return n;
}

int sc_duty(harness_t *h) { return h->dir ? -(int)h->ocr : (int)h->ocr; }

/* A 10 us trigger pulse starting at ``cycle`` (kept in order). Returns 0 if full. */
int sc_trigger_at(harness_t *h, uint64_t cycle) {
    if (h->n_trig == MAX_TRIG) return 0;
    int i = h->n_trig;
    while (i > 0 && h->trig[i - 1] > cycle) {
        h->trig[i] = h->trig[i - 1];
        i--;
    }
    h->trig[i] = cycle;
    h->n_trig++;
    if (!h->trig_high) {
        uint64_t first = h->trig[0];
        avr_cycle_timer_register(h->avr, first > h->avr->cycle ? first - h->avr->cycle : 1, trig_cb, h);
    }
    return 1;
}

/* simavr 1.6 counts a parity bit in every UART frame (11 bits for 8N1); the real
 * frame is start + 8 data + stop = 10 bits.  Call after the firmware has set the
 * baud rate; returns the corrected cycles per byte (0: no UART0 found). */
uint64_t sc_fix_uart_frame(harness_t *h) {
    for (avr_io_t *io = h->avr->io_port; io; io = io->next) {
        if (io->kind && strcmp(io->kind, "uart") == 0 && ((avr_uart_t *)io)->name == '0') {
            avr_uart_t *u = (avr_uart_t *)io;
            u->cycles_per_byte = u->cycles_per_byte * 10 / 11;
            return u->cycles_per_byte;
        }
    }
    return 0;
}

uint64_t sc_last_tick_cycle(harness_t *h) { return h->last_tick_cycle; }
uint64_t sc_ticks_pending(harness_t *h) { return h->n_ticks_pending; }
uint64_t sc_spi_reads(harness_t *h) { return h->spi_reads; }
uint64_t sc_lost(harness_t *h) { return h->out_lost + h->ev_lost; }

int sc_read_ram(harness_t *h, uint32_t addr, uint8_t *buf, int n) {
    if (addr + (uint32_t)n > (uint32_t)h->avr->ramend + 1) return 0;
    memcpy(buf, h->avr->data + addr, (size_t)n);
    return n;
}

int sc_write_ram(harness_t *h, uint32_t addr, const uint8_t *buf, int n) {
    if (addr + (uint32_t)n > (uint32_t)h->avr->ramend + 1) return 0;
    memcpy(h->avr->data + addr, buf, (size_t)n);
    return n;
}

uint32_t sc_ramend(harness_t *h) { return h->avr->ramend; }

int sc_state(harness_t *h) { return h->avr->state; }
