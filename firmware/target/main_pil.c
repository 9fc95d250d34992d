/* The controller device: the 270 Hz control step behind a serial link
 * (processor in the loop).  USART1 of the STM32F4 (QEMU maps -serial to it),
 * frames as docs/protocol.md ("Controller device"): COBS-encoded, 0x00
 * delimited, CRC-32.  CONFIG (0x06) configures and resets the step;
 * MEASUREMENT (0x05) runs one step; each is answered with STEP (0x07): the
 * activations as COMMAND codes, the estimate and forces, the fault bits. */
#include <stdint.h>
#include <string.h>

#include "magman_fw.h"

#define USART1_SR (*(volatile uint32_t *)0x40011000u)
#define USART1_DR (*(volatile uint32_t *)0x40011004u)
#define USART1_BRR (*(volatile uint32_t *)0x40011008u)
#define USART1_CR1 (*(volatile uint32_t *)0x4001100Cu)
#define RCC_APB2ENR (*(volatile uint32_t *)0x40023844u)
#define SR_RXNE (1u << 5)
#define SR_TXE (1u << 7)

#define MSG_MEASUREMENT 0x05u
#define MSG_CONFIG 0x06u
#define MSG_STEP 0x07u
#define MAX_FRAME (24 + MM_CFG_MAX * 8 + MM_MAX_BALLS * 8 + 16)

static mm_step_t step;
static mm_command_t cmd;
static mm_measurement_t meas[MM_MAX_MEAS];
/* One receive buffer, decoded in place (COBS output never overtakes its input);
 * a double array based 4 bytes off 8-byte alignment, so that CONFIG's f64
 * array at frame offset 20 is aligned and read in place. */
static double rx_store[(MAX_FRAME + 16) / 8];
#define RX ((uint8_t *)rx_store + 4)
#define RX_SIZE ((int)sizeof rx_store - 4)
static uint8_t tx[12 + 12 + 2 * MM_MAX_COILS + 32 * MM_MAX_BALLS + 4];
static uint32_t crc_table[16]; /* nibble table: 64 bytes of RAM instead of 1 KiB */
static uint32_t tx_seq;
static int configured;

static void crc_init(void)
{
    for (uint32_t i = 0; i < 16u; ++i) {
        uint32_t c = i;
        for (int k = 0; k < 4; ++k)
            c = (c & 1u) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
        crc_table[i] = c;
    }
}

/* CRC-32/ISO-HDLC (zlib.crc32), four bits at a time */
static uint32_t crc32(const uint8_t *p, uint32_t n)
{
    uint32_t c = 0xFFFFFFFFu;
    while (n--) {
        c ^= *p++;
        c = crc_table[c & 0xFu] ^ (c >> 4);
        c = crc_table[c & 0xFu] ^ (c >> 4);
    }
    return c ^ 0xFFFFFFFFu;
}

static void put_byte(uint8_t b)
{
    while (!(USART1_SR & SR_TXE)) {
    }
    USART1_DR = b;
}

/* Received bytes: the USART1 interrupt fills a ring, the main loop sleeps (WFI)
 * while it is empty, so that the core idles between frames instead of polling
 * (an emulator then serves the serial line at full speed, too). */
#define NVIC_ISER1 (*(volatile uint32_t *)0xE000E104u)
static volatile uint8_t ring[512];
static volatile uint32_t ring_head, ring_tail;

void USART1_IRQHandler(void);
void USART1_IRQHandler(void)
{
    while (USART1_SR & SR_RXNE) {
        const uint8_t b = (uint8_t)(USART1_DR & 0xFFu);
        const uint32_t next = (ring_head + 1u) % sizeof ring;
        if (next != ring_tail) { /* full: the byte is dropped, the frame fails its CRC */
            ring[ring_head] = b;
            ring_head = next;
        }
    }
}

static uint8_t get_byte(void)
{
    while (ring_tail == ring_head) {
        /* Sleep with interrupts masked: a byte arriving between the test and WFI
         * still wakes the core (WFI wakes on a pending interrupt even under
         * PRIMASK) and is taken at cpsie, instead of being handled just before
         * WFI and leaving the core asleep with a full ring.  A byte received
         * before the interrupt was enabled raised none: drain it directly. */
        __asm volatile("cpsid i" ::: "memory");
        if (USART1_SR & SR_RXNE)
            USART1_IRQHandler();
        else if (ring_tail == ring_head)
            __asm volatile("wfi");
        __asm volatile("cpsie i" ::: "memory");
    }
    const uint8_t b = ring[ring_tail];
    ring_tail = (ring_tail + 1u) % sizeof ring;
    return b;
}

/* COBS decode (in place allowed: out <= in): the decoded length, or -1 (not COBS). */
static int cobs_decode(const uint8_t *in, int n, uint8_t *out)
{
    int i = 0, o = 0;
    while (i < n) {
        const int code = in[i++];
        if (code == 0 || i + code - 1 > n)
            return -1;
        for (int k = 1; k < code; ++k)
            out[o++] = in[i++];
        if (code < 0xFF && i < n)
            out[o++] = 0;
    }
    return o;
}

/* COBS-encode a frame straight onto the line, then the 0x00 delimiter. */
static void send_cobs(const uint8_t *in, int n)
{
    int start = 0;
    while (start <= n) {
        int run = 0; /* bytes before the next zero (or the end), at most 254 */
        while (start + run < n && in[start + run] != 0 && run < 254)
            ++run;
        put_byte((uint8_t)(run + 1));
        for (int k = 0; k < run; ++k)
            put_byte(in[start + k]);
        start += run;
        if (run == 254 && start < n)
            continue; /* a full block: no zero consumed */
        ++start;      /* skip the zero (or step past the end) */
    }
    put_byte(0);
}

static void send_frame(uint8_t type, uint8_t flags, int payload)
{
    tx[0] = 0x4D;
    tx[1] = 0x01;
    tx[2] = type;
    tx[3] = flags;
    memcpy(tx + 4, &tx_seq, 4);
    ++tx_seq;
    const uint32_t c = crc32(tx, (uint32_t)(8 + payload));
    memcpy(tx + 8 + payload, &c, 4);
    send_cobs(tx, 12 + payload);
}

static float rd_f32(const uint8_t *p)
{
    float v;
    memcpy(&v, p, 4);
    return v;
}

static double rd_f64(const uint8_t *p)
{
    double v;
    memcpy(&v, p, 8);
    return v;
}

/* STEP: [8] u32 answered seq, [12] u32 faults, [16] u16 K, [18] u8 B, [19] u8 flag,
 * [20] u16 codes[K], then f32 estimate[B][4], force_desired[B][2], force_model[B][2]. */
static void reply_step(uint32_t answered, int K, int B, const mm_command_t *c, int status)
{
    uint8_t *p = tx + 8;
    memcpy(p, &answered, 4);
    const uint32_t faults = c ? c->faults : (uint32_t)status;
    memcpy(p + 4, &faults, 4);
    const uint16_t k16 = (uint16_t)K;
    memcpy(p + 8, &k16, 2);
    p[10] = (uint8_t)B;
    p[11] = (uint8_t)(c ? c->flag : 0);
    p += 12;
    for (int k = 0; k < K; ++k) {
        /* quantise as the PC does: round(clip(u, 0, 1) * 65535) */
        const float u = mm_clamp(c->activations[k], 0.0f, 1.0f);
        const uint16_t q = (uint16_t)(u * 65535.0f + 0.5f);
        memcpy(p, &q, 2);
        p += 2;
    }
    for (int b = 0; b < B; ++b) {
        memcpy(p, c->estimate[b], 16);
        memcpy(p + 16, c->force_desired[b], 8);
        memcpy(p + 24, c->force_model[b], 8);
        p += 32;
    }
    send_frame(MSG_STEP, (uint8_t)(c && c->all_off ? 1u : 0u), (int)(p - (tx + 8)));
}

static void handle(const uint8_t *f, int n)
{
    if (n < 12 || f[0] != 0x4D || f[1] != 0x01)
        return;
    uint32_t crc;
    memcpy(&crc, f + n - 4, 4);
    if (crc32(f, (uint32_t)(n - 4)) != crc)
        return;
    uint32_t seq;
    memcpy(&seq, f + 4, 4);
    const uint8_t *p = f + 8;
    const int payload = n - 12;
    if (f[2] == MSG_CONFIG && payload >= 12) {
        /* [8] u16 n_cfg, [10] u8 B, [11] reserved, [12] f64 t0, [20] f64 cfg[n], f32 pos[B][2] */
        uint16_t ncfg;
        memcpy(&ncfg, p, 2);
        const int B = p[2];
        if (ncfg > MM_CFG_MAX || B > MM_MAX_BALLS || payload != 12 + 8 * ncfg + 8 * B) {
            reply_step(seq, 0, 0, NULL, 1);
            return;
        }
        const double t0 = rd_f64(p + 4);
        const double *cfg = (const double *)(const void *)(p + 12); /* 8-aligned, see RX */
        float pos[MM_MAX_BALLS][2];
        for (int b = 0; b < B; ++b) {
            pos[b][0] = rd_f32(p + 12 + 8 * ncfg + 8 * b);
            pos[b][1] = rd_f32(p + 16 + 8 * ncfg + 8 * b);
        }
        const int rc = mm_configure(&step, cfg, ncfg);
        configured = rc == 0;
        if (configured)
            mm_step_reset(&step, t0, (const float(*)[2])pos);
        reply_step(seq, 0, 0, NULL, rc == 0 ? 0 : 2);
        return;
    }
    if (f[2] == MSG_MEASUREMENT && payload >= 16 && configured) {
        /* [8] f64 t, [16] u8 B, [17] u8 M, [18] u8 driver (0 none, 1 ok, 2 fault),
         * [19] reserved, [20] f32 ack age, [24] M x (f64 capture, i32 frame_id, f32 pos[B][2]) */
        const double t = rd_f64(p);
        const int B = p[8], M = p[9];
        const int K = step.cfg.n_coils;
        if (B != step.cfg.n_balls || M > MM_MAX_MEAS || payload != 16 + M * (12 + 8 * B))
            return;
        const int driver = p[10] == 0 ? -1 : (p[10] == 1 ? 1 : 0);
        const double age = (double)rd_f32(p + 12);
        const uint8_t *q = p + 16;
        for (int i = 0; i < M; ++i) {
            meas[i].capture_s = rd_f64(q);
            memcpy(&meas[i].frame_id, q + 8, 4);
            for (int b = 0; b < B; ++b) {
                meas[i].positions_m[b][0] = rd_f32(q + 12 + 8 * b);
                meas[i].positions_m[b][1] = rd_f32(q + 16 + 8 * b);
            }
            q += 12 + 8 * B;
        }
        mm_step(&step, t, meas, M, driver, age, &cmd);
        reply_step(seq, K, B, &cmd, 0);
    }
}

int main(void)
{
    RCC_APB2ENR |= 1u << 4; /* USART1 clock */
    USART1_BRR = 0x0B6u;    /* 921600 baud at 84 MHz APB2 (the emulator ignores it) */
    USART1_CR1 = (1u << 13) | (1u << 5) | (1u << 3) | (1u << 2); /* UE, RXNEIE, TE, RE */
    NVIC_ISER1 = 1u << (37 - 32);                                  /* USART1 = IRQ 37 */
    crc_init();
    int n = 0, overflow = 0;
    for (;;) {
        const uint8_t b = get_byte();
        if (b != 0) {
            if (n < RX_SIZE)
                RX[n++] = b;
            else
                overflow = 1;
            continue;
        }
        const int len = overflow ? -1 : cobs_decode(RX, n, RX);
        n = 0;
        overflow = 0;
        if (len > 0)
            handle(RX, len);
    }
}
