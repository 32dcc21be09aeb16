#include "fake_board.h"

#include <string.h>

#include "daqfw/board.h"

struct fake_board fake;

void fake_reset(void) {
    memset(&fake, 0, sizeof fake);
    fake.tx_room = FAKE_LINK_SIZE;
}

daq_identity_t fake_identity(void) {
    daq_identity_t id;
    memset(&id, 0, sizeof id);
    id.sample_rate_hz = 20000;
    id.serial = 7;
    id.max_block = 100;
    id.max_output_delay = 64;
    id.default_watchdog_ms = 50;
    id.dac_zero_code = DAQ_CODE_MIN;
    id.dac_abs_max_code = DAQ_CODE_MAX;
    id.n_channels = 2;
    id.dac_hi_v = 10.0f;
    id.ch_hi_v[0] = 5.0f;
    id.ch_hi_v[1] = 10.0f;
    memcpy(id.name, "unit-test", 9);
    return id;
}

void fake_rx(const uint8_t *p, size_t n) {
    if (fake.rx_pos == fake.rx_len) fake.rx_pos = fake.rx_len = 0;
    memcpy(fake.rx + fake.rx_len, p, n);
    fake.rx_len += n;
}

void board_adc_sample(int16_t *codes) { codes[0] = codes[1] = 0; }

void board_dac_write(int16_t code) {
    fake.dac = code;
    fake.dac_writes++;
}

void board_hv_enable(bool on) {
    fake.hv = on;
    fake.hv_writes++;
}

size_t board_link_read(uint8_t *buf, size_t max) {
    size_t n = fake.rx_len - fake.rx_pos;
    if (n > max) n = max;
    memcpy(buf, fake.rx + fake.rx_pos, n);
    fake.rx_pos += n;
    return n;
}

size_t board_link_write(const uint8_t *buf, size_t n) {
    if (n > fake.tx_room) n = fake.tx_room;
    if (n > FAKE_LINK_SIZE - fake.tx_len) n = FAKE_LINK_SIZE - fake.tx_len;
    memcpy(fake.tx + fake.tx_len, buf, n);
    fake.tx_len += n;
    fake.tx_room -= n;
    return n;
}

uint32_t board_time_us(void) { return fake.time_us; }

uint32_t board_irq_save(void) { return (uint32_t)fake.irq_depth++; }

void board_irq_restore(uint32_t s) {
    if ((int)s != fake.irq_depth - 1) fake.irq_unbalanced++;
    fake.irq_depth = (int)s;
}

void board_barrier(void) {}
