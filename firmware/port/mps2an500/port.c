/* A port to the Arm MPS2 AN500 board as QEMU emulates it (`qemu-system-arm -M mps2-an500`,
 * Cortex-M7): the cross-built core talking to the host driver over an emulated UART, for a
 * test (tests/test_firmware_qemu.py).  Not a bench DAQ: the ADC codes are synthetic (Vout at
 * its 2.25 V rest, the monitor channel echoing the DAC), the DAC and HV line are variables.
 *
 * Memory map and devices as QEMU's MPS2 model gives them for AN500 (the AN385 layout, see the
 * Arm application note AN385 and the Cortex-M System Design Kit TRM, DDI0479): ZBT SSRAM1 at
 * 0x00000000 (code), SSRAM2/3 at 0x20000000 (data, stack); CMSDK APB timer 0 at 0x40000000 on
 * IRQ 8 (the sample clock), timer 1 at 0x40001000 (the microsecond clock), CMSDK APB UART 0 at
 * 0x40004000 (the link), all clocked at 25 MHz. */
#include <stdbool.h>
#include <stdint.h>

#include "daqfw/board.h"
#include "daqfw/daq.h"

#define REG32(a) (*(volatile uint32_t *)(a))
#define SYSCLK_HZ 25000000u
#define SAMPLE_HZ 20000u

/* CMSDK APB timer: CTRL (bit 0 enable, bit 3 interrupt enable), VALUE, RELOAD, INTCLEAR */
#define TIMER0 0x40000000u
#define TIMER1 0x40001000u
#define TIMER_CTRL(t) REG32((t) + 0x00u)
#define TIMER_VALUE(t) REG32((t) + 0x04u)
#define TIMER_RELOAD(t) REG32((t) + 0x08u)
#define TIMER_INTCLEAR(t) REG32((t) + 0x0Cu)
#define TIMER_CTRL_EN (1u << 0)
#define TIMER_CTRL_IRQEN (1u << 3)
#define IRQ_TIMER0 8u

/* CMSDK APB UART: DATA, STATE (bit 0 TX full, bit 1 RX full), CTRL (bit 0 TX, bit 1 RX
 * enable), BAUDDIV (>= 16) */
#define UART0 0x40004000u
#define UART_DATA REG32(UART0 + 0x00u)
#define UART_STATE REG32(UART0 + 0x04u)
#define UART_CTRL REG32(UART0 + 0x08u)
#define UART_BAUDDIV REG32(UART0 + 0x10u)
#define UART_STATE_TXFULL (1u << 0)
#define UART_STATE_RXFULL (1u << 1)

#define NVIC_ISER0 REG32(0xE000E100u)

static daq_t daq;
static volatile int16_t dac_code = DAQ_CODE_MIN;
static volatile bool hv_on;

static const daq_identity_t identity = {
    .sample_rate_hz = SAMPLE_HZ,
    .serial = 500,
    .max_block = DAQ_MAX_BLOCK,
    .max_output_delay = 64,
    .min_output_delay = 0,
    .default_watchdog_ms = 50,
    .caps = 0,
    .dac_zero_code = DAQ_CODE_MIN,
    .dac_abs_max_code = DAQ_CODE_MAX,
    .n_channels = 2,
    .dac_lo_v = 0.0f,
    .dac_hi_v = 10.0f,
    .ch_lo_v = {0.0f, 0.0f},
    .ch_hi_v = {5.0f, 10.0f},
    .name = "gripperd-qemu",
};

void board_adc_sample(int16_t *codes) {
    codes[0] = -3277;                       /* 2.25 V of 0..5 V */
    codes[1] = hv_on ? dac_code : DAQ_CODE_MIN; /* the monitor: the amplifier input, 0..10 V */
}

void board_dac_write(int16_t code) { dac_code = code; }
void board_hv_enable(bool on) { hv_on = on; }

size_t board_link_read(uint8_t *buf, size_t max) {
    size_t n = 0;
    while (n < max && (UART_STATE & UART_STATE_RXFULL)) buf[n++] = (uint8_t)UART_DATA;
    return n;
}

size_t board_link_write(const uint8_t *buf, size_t n) {
    size_t k = 0;
    while (k < n && !(UART_STATE & UART_STATE_TXFULL)) UART_DATA = buf[k++];
    return k;
}

/* board_irq_save, board_irq_restore, board_barrier: port/cortexm/cortexm.c */

/* Timer 1 counts down from 0xFFFFFFFF at 25 MHz; elapsed ticks extended in software. */
static uint32_t last_value = 0xFFFFFFFFu, tick_rest, micros;

uint32_t board_time_us(void) {
    uint32_t s = board_irq_save();
    uint32_t v = TIMER_VALUE(TIMER1);
    tick_rest += last_value - v;
    last_value = v;
    micros += tick_rest / (SYSCLK_HZ / 1000000u);
    tick_rest %= SYSCLK_HZ / 1000000u;
    uint32_t t = micros;
    board_irq_restore(s);
    return t;
}

void timer0_isr(void) {
    TIMER_INTCLEAR(TIMER0) = 1u;
    int16_t adc[2];
    board_adc_sample(adc);
    board_dac_write(daq_isr(&daq, adc));
}

int main(void) {
    UART_BAUDDIV = 16u;
    UART_CTRL = 3u; /* TX and RX enabled, no interrupts: the main loop polls */
    TIMER_RELOAD(TIMER1) = 0xFFFFFFFFu;
    TIMER_VALUE(TIMER1) = 0xFFFFFFFFu;
    TIMER_CTRL(TIMER1) = TIMER_CTRL_EN;
    daq_init(&daq, &identity);
    TIMER_RELOAD(TIMER0) = SYSCLK_HZ / SAMPLE_HZ - 1u;
    TIMER_VALUE(TIMER0) = SYSCLK_HZ / SAMPLE_HZ - 1u;
    NVIC_ISER0 = 1u << IRQ_TIMER0;
    TIMER_CTRL(TIMER0) = TIMER_CTRL_EN | TIMER_CTRL_IRQEN;
    for (;;) daq_poll(&daq);
}

/* ---------------------------------------------------------------- startup */
extern uint32_t _sbss, _ebss, _estack;
void reset_handler(void);
static void default_handler(void) {
    for (;;) {
    }
}
typedef void (*vector_t)(void);
__attribute__((section(".vectors"), used)) const vector_t vectors[16 + 32] = {
    [0] = (vector_t)(uintptr_t)&_estack,
    [1] = reset_handler,
    [2] = default_handler,
    [3] = default_handler,
    [4] = default_handler,
    [5] = default_handler,
    [6] = default_handler,
    [16 + IRQ_TIMER0] = timer0_isr,
};

void reset_handler(void) {
    for (uint32_t *p = &_sbss; p < &_ebss;) *p++ = 0; /* QEMU loaded .text and .data */
    REG32(0xE000ED88u) |= 0xFu << 20;                  /* CPACR: the FPU (hard-float ABI) */
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    __asm__ volatile("cpsie i" ::: "memory");
    main();
}
