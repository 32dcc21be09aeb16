/* The Teensy 4.1 port of the DAQ firmware core (docs/firmware.md for the board and wiring).
 *
 *   PIT channel 0, 20 kHz  -> pit_isr: both ADCs convert at once, read over LPSPI4, the core's
 *                             ISR, the DAC code it returns written over LPSPI4
 *   main loop              -> usb_cdc_task, daq_poll, link loss -> daq_link_down
 *
 * Parts (docs/firmware.md): 2 x TI ADS8860 (16-bit SAR ADC, 0..VREF = 5 V; channel 0 MS3110
 * Vout, channel 1 the amplifier monitor through a 1:2 divider), 1 x Analog Devices AD5541A
 * (16-bit DAC, 0..VREF = 5 V, x2 buffer to the amplifier's 0..10 V input).  Neither has a
 * register to program: the ADCs' conversion starts on CONVST, each one's DIN low enables its
 * SDO (the datasheet's 4-wire CS mode), and the DAC takes a 16-bit straight-binary word that
 * it applies when SYNC rises (LDAC tied low).
 *
 * Pins (Teensy 4.1 numbering -> pad -> function):
 *   2  GPIO_EMC_04  GPIO4_IO04  HV_EN     amplifier enable, active high (pulled low on the board)
 *   3  GPIO_EMC_05  GPIO4_IO05  CONVST    both ADCs
 *   4  GPIO_EMC_06  GPIO4_IO06  ADC0_DIN  Vout ADC: low = its SDO drives MISO
 *   5  GPIO_EMC_08  GPIO4_IO08  ADC1_DIN  monitor ADC
 *   10 GPIO_B0_00   GPIO2_IO00  DAC_SYNC  active low
 *   11 GPIO_B0_02   LPSPI4_SDO  MOSI -> DAC DIN
 *   12 GPIO_B0_01   LPSPI4_SDI  MISO <- both ADC SDO (3-state when not selected)
 *   13 GPIO_B0_03   LPSPI4_SCK  SCLK, SPI mode 0
 *
 * Clocks: the port runs at the clocks the boot ROM leaves (it does not raise the core to
 * 600 MHz; CORE_HZ is what the cycle counter is taken to count).  The PIT runs from the
 * 24 MHz oscillator (PERCLK), so the sample rate does not depend on that. */
#include <stdbool.h>
#include <stdint.h>
#include <string.h>

#include "daqfw/board.h"
#include "daqfw/daq.h"
#include "imxrt1062.h"
#include "usb_cdc.h"

#ifndef CORE_HZ
#define CORE_HZ 396000000u /* the boot ROM's core clock on the i.MX RT1062 [check on the board] */
#endif
#define PIT_HZ 24000000u
#define SAMPLE_HZ 20000u
#define T_CONV_CYCLES ((CORE_HZ / 1000000u) * 800u / 1000u) /* 0.8 us >= ADS8860 t_conv max 710 ns */

#define PIN_HV_EN (1u << 4)     /* GPIO4 */
#define PIN_CONVST (1u << 5)    /* GPIO4 */
#define PIN_ADC0_DIN (1u << 6)  /* GPIO4 */
#define PIN_ADC1_DIN (1u << 8)  /* GPIO4 */
#define PIN_DAC_SYNC (1u << 0)  /* GPIO2 */

static daq_t daq;

static const daq_identity_t identity = {
    .sample_rate_hz = SAMPLE_HZ,
    .serial = 1,
    .max_block = DAQ_MAX_BLOCK,
    .max_output_delay = 64,
    .min_output_delay = 0,
    .default_watchdog_ms = 50,
    .caps = 0,
    .dac_zero_code = DAQ_CODE_MIN,     /* DAC word 0 = 0 V */
    .dac_abs_max_code = DAQ_CODE_MAX,  /* the x2 stage tops out at the amplifier's 10 V input */
    .n_channels = 2,
    .dac_lo_v = 0.0f,
    .dac_hi_v = 10.0f,
    .ch_lo_v = {0.0f, 0.0f},
    .ch_hi_v = {5.0f, 10.0f},
    .name = "gripperd-daq",
};

/* ---------------------------------------------------------------- LPSPI4 */
static uint16_t spi16(uint16_t tx) {
    LPSPI4_TDR = tx;
    while (LPSPI_FSR_RXCOUNT(LPSPI4_FSR) == 0) {
    }
    return (uint16_t)LPSPI4_RDR;
}

static void spi_init(void) {
    /* LPSPI clock root: PLL2 (528 MHz) / (PODF + 1) = 132 MHz; SCK = root / (SCKDIV + 2) */
    CCM_CCGR1 &= ~(CCM_CCGR_ON << CCM_CCGR1_LPSPI4_SHIFT);
    CCM_CBCMR = (CCM_CBCMR & ~(CCM_CBCMR_LPSPI_CLK_SEL_MASK | CCM_CBCMR_LPSPI_PODF_MASK)) |
                CCM_CBCMR_LPSPI_CLK_SEL(2) | CCM_CBCMR_LPSPI_PODF(3);
    CCM_CCGR1 |= CCM_CCGR_ON << CCM_CCGR1_LPSPI4_SHIFT;
    uint32_t pad = IOMUXC_PAD_DSE(6) | IOMUXC_PAD_SPEED(2);
    IOMUXC_MUX_GPIO_B0_01 = IOMUXC_MUX_ALT3 | IOMUXC_MUX_SION;
    IOMUXC_MUX_GPIO_B0_02 = IOMUXC_MUX_ALT3 | IOMUXC_MUX_SION;
    IOMUXC_MUX_GPIO_B0_03 = IOMUXC_MUX_ALT3 | IOMUXC_MUX_SION;
    IOMUXC_PAD_GPIO_B0_01 = pad;
    IOMUXC_PAD_GPIO_B0_02 = pad;
    IOMUXC_PAD_GPIO_B0_03 = pad;
    IOMUXC_LPSPI4_SDI_SELECT_INPUT = 0; /* the GPIO_B0 pads */
    IOMUXC_LPSPI4_SDO_SELECT_INPUT = 0;
    IOMUXC_LPSPI4_SCK_SELECT_INPUT = 0;
    LPSPI4_CR = LPSPI_CR_RST;
    LPSPI4_CR = 0;
    LPSPI4_CFGR1 = LPSPI_CFGR1_MASTER;
    LPSPI4_CCR = LPSPI_CCR_SCKDIV(4) | LPSPI_CCR_DBT(2) | LPSPI_CCR_PCSSCK(2) |
                 LPSPI_CCR_SCKPCS(2); /* SCK = 132 MHz / 6 = 22 MHz */
    LPSPI4_CR = LPSPI_CR_MEN | LPSPI_CR_RRF | LPSPI_CR_RTF;
    LPSPI4_TCR = LPSPI_TCR_FRAMESZ(15) | LPSPI_TCR_PRESCALE(0); /* 16-bit frames, mode 0 */
}

/* ---------------------------------------------------------------- GPIO */
static void gpio_init(void) {
    CCM_CCGR0 |= CCM_CCGR_ON << CCM_CCGR0_GPIO2_SHIFT;
    CCM_CCGR3 |= CCM_CCGR_ON << CCM_CCGR3_GPIO4_SHIFT;
    /* levels first (HV off, converters deselected), then outputs, then the pad mux */
    GPIO_DR_CLEAR(GPIO4_BASE) = PIN_HV_EN | PIN_CONVST;
    GPIO_DR_SET(GPIO4_BASE) = PIN_ADC0_DIN | PIN_ADC1_DIN;
    GPIO_DR_SET(GPIO2_BASE) = PIN_DAC_SYNC;
    GPIO_GDIR(GPIO4_BASE) |= PIN_HV_EN | PIN_CONVST | PIN_ADC0_DIN | PIN_ADC1_DIN;
    GPIO_GDIR(GPIO2_BASE) |= PIN_DAC_SYNC;
    IOMUXC_MUX_GPIO_EMC_04 = IOMUXC_MUX_ALT5;
    IOMUXC_MUX_GPIO_EMC_05 = IOMUXC_MUX_ALT5;
    IOMUXC_MUX_GPIO_EMC_06 = IOMUXC_MUX_ALT5;
    IOMUXC_MUX_GPIO_EMC_08 = IOMUXC_MUX_ALT5;
    IOMUXC_MUX_GPIO_B0_00 = IOMUXC_MUX_ALT5;
}

/* ---------------------------------------------------------------- the board interface */
static void delay_cycles(uint32_t n) {
    uint32_t t0 = DWT_CYCCNT;
    while (DWT_CYCCNT - t0 < n) {
    }
}

void board_adc_sample(int16_t *codes) {
    GPIO_DR_SET(GPIO4_BASE) = PIN_CONVST; /* both ADCs sample now */
    delay_cycles(T_CONV_CYCLES);
    GPIO_DR_CLEAR(GPIO4_BASE) = PIN_ADC0_DIN;
    uint16_t v0 = spi16(0xFFFF);
    GPIO_DR_SET(GPIO4_BASE) = PIN_ADC0_DIN;
    GPIO_DR_CLEAR(GPIO4_BASE) = PIN_ADC1_DIN;
    uint16_t v1 = spi16(0xFFFF);
    GPIO_DR_SET(GPIO4_BASE) = PIN_ADC1_DIN;
    GPIO_DR_CLEAR(GPIO4_BASE) = PIN_CONVST;
    /* straight binary 0..65535 over 0..VREF -> the protocol's code, -32768 = lo */
    codes[0] = (int16_t)((int32_t)v0 - 32768);
    codes[1] = (int16_t)((int32_t)v1 - 32768);
}

void board_dac_write(int16_t code) {
    GPIO_DR_CLEAR(GPIO2_BASE) = PIN_DAC_SYNC;
    (void)spi16((uint16_t)((int32_t)code + 32768));
    GPIO_DR_SET(GPIO2_BASE) = PIN_DAC_SYNC; /* the AD5541A updates on SYNC rising */
}

void board_hv_enable(bool on) {
    if (on)
        GPIO_DR_SET(GPIO4_BASE) = PIN_HV_EN;
    else
        GPIO_DR_CLEAR(GPIO4_BASE) = PIN_HV_EN;
}

size_t board_link_read(uint8_t *buf, size_t max) { return usb_cdc_read(buf, max); }
size_t board_link_write(const uint8_t *buf, size_t n) { return usb_cdc_write(buf, n); }

/* board_irq_save, board_irq_restore, board_barrier: port/cortexm/cortexm.c */

/* Microseconds from the core's cycle counter, extended in software (CYCCNT wraps in about
 * 10 s; the ISR reads the clock every 50 us while armed, the main loop constantly). */
static uint32_t last_cycles, cycle_rest, micros;

uint32_t board_time_us(void) {
    uint32_t s = board_irq_save();
    uint32_t now = DWT_CYCCNT;
    cycle_rest += now - last_cycles;
    last_cycles = now;
    micros += cycle_rest / (CORE_HZ / 1000000u);
    cycle_rest %= CORE_HZ / 1000000u;
    uint32_t t = micros;
    board_irq_restore(s);
    return t;
}

/* ---------------------------------------------------------------- the sample ISR */
void pit_isr(void) {
    PIT_TFLG0 = PIT_TFLG_TIF;
    int16_t adc[2];
    board_adc_sample(adc);
    board_dac_write(daq_isr(&daq, adc));
    if (PIT_TFLG0 & PIT_TFLG_TIF) daq_fault(&daq); /* the next tick came before this one ended */
}

static void pit_init(void) {
    CCM_CSCMR1 = (CCM_CSCMR1 & ~CCM_CSCMR1_PERCLK_PODF_MASK) | CCM_CSCMR1_PERCLK_CLK_SEL;
    CCM_CCGR1 |= CCM_CCGR_ON << CCM_CCGR1_PIT_SHIFT;
    PIT_MCR = 0; /* module on */
    PIT_LDVAL0 = PIT_HZ / SAMPLE_HZ - 1u;
    PIT_TFLG0 = PIT_TFLG_TIF;
    NVIC_IPR8(IRQ_PIT) = 0; /* the highest priority: nothing delays the sample */
    NVIC_ISER(IRQ_PIT / 32u) = 1u << (IRQ_PIT % 32u);
    PIT_TCTRL0 = PIT_TCTRL_TIE | PIT_TCTRL_TEN;
}

/* ---------------------------------------------------------------- main */
int main(void) {
    DEMCR |= DEMCR_TRCENA;
    DWT_CYCCNT = 0;
    DWT_CTRL |= DWT_CTRL_CYCCNTENA;
    gpio_init(); /* HV off before anything else */
    spi_init();
    board_dac_write(identity.dac_zero_code);
    daq_init(&daq, &identity);
    usb_cdc_init();
    pit_init();
    bool connected = false;
    for (;;) {
        usb_cdc_task();
        bool now = usb_cdc_connected();
        if (connected && !now) daq_link_down(&daq); /* USB reset, suspend or DTR drop */
        connected = now;
        daq_poll(&daq);
    }
}
