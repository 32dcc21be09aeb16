/* Host tests of the Teensy port's hardware-free parts: the USB control logic and descriptors
 * (port/teensy41/usb_ctrl.c), fed the SETUP packets a host sends while it enumerates and opens
 * the port, and the FlexSPI NOR configuration block (port/teensy41/flexspi_nor_config.c).
 * Expected bytes are written out here from USB 2.0 chapter 9, CDC 1.1 / PSTN120 and the
 * Winbond W25Q64JV datasheet, not taken from the code under test. */
#include <stdio.h>
#include <string.h>

#include "check.h"

#include "flexspi_nor_config.h"
#include "usb_ctrl.h"


static usb_ctrl_t C;

static usb_ctrl_reply_t req(uint8_t bm, uint8_t b, uint16_t v, uint16_t i, uint16_t l) {
    const uint8_t raw[8] = {bm, b, (uint8_t)v, (uint8_t)(v >> 8), (uint8_t)i, (uint8_t)(i >> 8),
                            (uint8_t)l, (uint8_t)(l >> 8)};
    return usb_ctrl_setup(&C, raw);
}

static bool in_is(usb_ctrl_reply_t r, const uint8_t *want, size_t n) {
    return r.kind == USB_CTRL_DATA_IN && r.len == n && r.data && memcmp(r.data, want, n) == 0 &&
           !r.zlp;
}

static bool stalled(usb_ctrl_reply_t r) { return r.kind == USB_CTRL_STALL; }

static void fresh(bool high_speed) {
    usb_ctrl_init(&C);
    usb_ctrl_set_speed(&C, high_speed);
}

static const uint8_t want_device[18] = {
    0x12, 0x01, 0x00, 0x02, 0x02, 0x00, 0x00, 0x40, /* bcdUSB 2.00, class CDC, EP0 64 */
    0x09, 0x12, 0x01, 0x00,                         /* VID 0x1209, PID 0x0001 (test PID) */
    0x00, 0x01, 0x01, 0x02, 0x03, 0x01};

static const uint8_t want_config_hs[67] = {
    0x09, 0x02, 0x43, 0x00, 0x02, 0x01, 0x00, 0x80, 0xFA,       /* 67 bytes, 2 interfaces */
    0x09, 0x04, 0x00, 0x00, 0x01, 0x02, 0x02, 0x00, 0x00,       /* if 0: CDC, ACM, 1 ep */
    0x05, 0x24, 0x00, 0x10, 0x01,                               /* header, CDC 1.10 */
    0x05, 0x24, 0x01, 0x00, 0x01,                               /* call management */
    0x04, 0x24, 0x02, 0x02,                                     /* ACM */
    0x05, 0x24, 0x06, 0x00, 0x01,                               /* union 0 -> 1 */
    0x07, 0x05, 0x81, 0x03, 0x10, 0x00, 0x08,                   /* 0x81 interrupt 16 */
    0x09, 0x04, 0x01, 0x00, 0x02, 0x0A, 0x00, 0x00, 0x00,       /* if 1: data, 2 eps */
    0x07, 0x05, 0x02, 0x02, 0x00, 0x02, 0x00,                   /* 0x02 bulk 512 */
    0x07, 0x05, 0x82, 0x02, 0x00, 0x02, 0x00};                  /* 0x82 bulk 512 */

/* A configuration descriptor's internal consistency: bLength of each descriptor, wTotalLength
 * their sum, bNumInterfaces the interfaces, each bNumEndpoints its endpoints; the bulk
 * endpoints' size.  Returns the number of bulk endpoints of size `bulk`. */
static int check_config(const uint8_t *d, size_t n, uint8_t type, uint16_t bulk) {
    CHECK(n >= 9 && d[0] == 9 && d[1] == type);
    CHECK((size_t)(d[2] | (d[3] << 8)) == n);
    size_t off = 0;
    int interfaces = 0, bulk_ok = 0, want_eps = -1, eps = 0;
    while (off < n) {
        uint8_t len = d[off], t = d[off + 1];
        CHECK(len >= 2 && off + len <= n);
        if (len < 2 || off + len > n) return -1;
        if (t == 4) {
            CHECK(len == 9);
            if (want_eps >= 0) CHECK(eps == want_eps);
            interfaces++;
            want_eps = d[off + 4];
            eps = 0;
        } else if (t == 5) {
            CHECK(len == 7);
            eps++;
            uint16_t mps = (uint16_t)(d[off + 4] | (d[off + 5] << 8));
            if ((d[off + 3] & 3u) == 2u && mps == bulk) bulk_ok++;
        } else if (t == 0x24) {
            CHECK(len >= 3);
        } else {
            CHECK(t == type && off == 0);
        }
        off += len;
    }
    CHECK(off == n);
    CHECK(eps == want_eps);
    CHECK(interfaces == d[4]);
    return bulk_ok;
}

static void test_descriptors(void) {
    uint8_t d[USB_CTRL_BUF];
    size_t n = usb_ctrl_descriptor(1, 0, true, d, sizeof d);
    CHECK(n == 18 && d[0] == n && memcmp(d, want_device, 18) == 0);
    CHECK(d[2] == 0x00 && d[3] == 0x02); /* bcdUSB 0x0200 */

    n = usb_ctrl_descriptor(2, 0, true, d, sizeof d);
    CHECK(n == sizeof want_config_hs && memcmp(d, want_config_hs, n) == 0);
    CHECK(check_config(d, n, 2, 512) == 2);
    n = usb_ctrl_descriptor(2, 0, false, d, sizeof d); /* at full speed: bulk 64 */
    CHECK(check_config(d, n, 2, 64) == 2);
    CHECK(d[43] == 16); /* the notification endpoint every 16 frames */
    n = usb_ctrl_descriptor(7, 0, true, d, sizeof d); /* other speed of a HS device: FS */
    CHECK(check_config(d, n, 7, 64) == 2);
    n = usb_ctrl_descriptor(7, 0, false, d, sizeof d);
    CHECK(check_config(d, n, 7, 512) == 2);

    static const uint8_t want_qualifier[10] = {0x0A, 0x06, 0x00, 0x02, 0x02, 0x00,
                                               0x00, 0x40, 0x01, 0x00};
    n = usb_ctrl_descriptor(6, 0, true, d, sizeof d);
    CHECK(n == 10 && memcmp(d, want_qualifier, 10) == 0);

    static const uint8_t want_lang[4] = {0x04, 0x03, 0x09, 0x04};
    n = usb_ctrl_descriptor(3, 0, true, d, sizeof d);
    CHECK(n == 4 && memcmp(d, want_lang, 4) == 0);
    static const uint8_t want_product[26] = {26, 3, 'g', 0, 'r', 0, 'i', 0, 'p', 0, 'p', 0,
                                             'e', 0, 'r', 0, 'd', 0, '-', 0, 'd', 0, 'a', 0,
                                             'q', 0};
    n = usb_ctrl_descriptor(3, 2, true, d, sizeof d);
    CHECK(n == 26 && memcmp(d, want_product, 26) == 0);
    for (uint8_t i = 1; i <= 3; i++) {
        n = usb_ctrl_descriptor(3, i, true, d, sizeof d);
        CHECK(n >= 4 && d[0] == n && d[1] == 3 && n % 2 == 0);
    }
    CHECK(usb_ctrl_descriptor(3, 4, true, d, sizeof d) == 0);
    CHECK(usb_ctrl_descriptor(4, 0, true, d, sizeof d) == 0);
    CHECK(usb_ctrl_descriptor(2, 1, true, d, sizeof d) == 0);
    CHECK(usb_ctrl_descriptor(2, 0, true, d, 66) == 0); /* does not fit: nothing */
}

/* what Linux does on plug-in and on opening /dev/ttyACM0 (the order of its usb core and
 * cdc-acm driver), at high speed */
static void test_enumerate_and_open(void) {
    fresh(true);
    CHECK(!usb_ctrl_connected(&C));
    usb_ctrl_reply_t r = req(0x80, 6, 0x0100, 0, 64); /* first GET_DESCRIPTOR(device), 64 */
    CHECK(in_is(r, want_device, 18));

    r = req(0x00, 5, 7, 0, 0); /* SET_ADDRESS 7 */
    CHECK(r.kind == USB_CTRL_STATUS_IN && r.actions == USB_CTRL_ACT_ADDRESS && C.address == 7);

    CHECK(in_is(req(0x80, 6, 0x0100, 0, 18), want_device, 18));
    uint8_t q[10] = {0x0A, 0x06, 0x00, 0x02, 0x02, 0x00, 0x00, 0x40, 0x01, 0x00};
    CHECK(in_is(req(0x80, 6, 0x0600, 0, 10), q, 10));
    CHECK(in_is(req(0x80, 6, 0x0200, 0, 9), want_config_hs, 9)); /* the header first */
    CHECK(in_is(req(0x80, 6, 0x0200, 0, 67), want_config_hs, 67));
    CHECK(in_is(req(0x80, 6, 0x0200, 0, 0xFF), want_config_hs, 67)); /* shorter: no ZLP (67
                                                                         is not n * 64) */
    r = req(0x80, 6, 0x0200, 0, 64); /* exactly 64 asked: 64 given, no ZLP */
    CHECK(r.kind == USB_CTRL_DATA_IN && r.len == 64 && !r.zlp);
    uint8_t lang[4] = {4, 3, 0x09, 0x04};
    CHECK(in_is(req(0x80, 6, 0x0300, 0, 255), lang, 4));
    uint8_t serial[10] = {10, 3, '0', 0, '0', 0, '0', 0, '1', 0};
    CHECK(in_is(req(0x80, 6, 0x0303, 0x0409, 255), serial, 10));
    uint8_t maker[18] = {18, 3, 'g', 0, 'r', 0, 'i', 0, 'p', 0, 'p', 0, 'e', 0, 'r', 0, 'd', 0};
    CHECK(in_is(req(0x80, 6, 0x0301, 0x0409, 255), maker, 18));

    r = req(0x00, 9, 1, 0, 0); /* SET_CONFIGURATION 1 */
    CHECK(r.kind == USB_CTRL_STATUS_IN && r.actions == USB_CTRL_ACT_CONFIGURE);
    CHECK(C.configuration == 1 && usb_ctrl_bulk_size(&C) == 512);
    uint8_t one = 1;
    CHECK(in_is(req(0x80, 8, 0, 0, 1), &one, 1)); /* GET_CONFIGURATION */
    CHECK(!usb_ctrl_connected(&C));               /* configured, DTR not yet held */
    CHECK(stalled(req(0x00, 5, 9, 0, 0)));        /* no SET_ADDRESS once configured */

    /* open: SET_LINE_CODING 115200 8N1 (7 bytes of data), SET_CONTROL_LINE_STATE DTR|RTS */
    uint8_t coding[7] = {0x00, 0x10, 0x0E, 0x00, 0, 0, 8}; /* 921600 8N1 */
    r = req(0x21, 0x20, 0, 0, 7);
    CHECK(r.kind == USB_CTRL_DATA_OUT && r.len == 7 && r.rx == C.buf);
    memcpy(r.rx, coding, 7);
    CHECK(usb_ctrl_data_out(&C, r.rx, 7));
    CHECK(in_is(req(0xA1, 0x21, 0, 0, 7), coding, 7)); /* GET_LINE_CODING: what was set */
    CHECK(!usb_ctrl_connected(&C));                    /* the line coding changes nothing */
    r = req(0x21, 0x22, 0x0003, 0, 0);
    CHECK(r.kind == USB_CTRL_STATUS_IN && r.actions == 0);
    CHECK(usb_ctrl_connected(&C));
    r = req(0x21, 0x22, 0x0002, 0, 0); /* DTR dropped (RTS still held): disconnected */
    CHECK(r.kind == USB_CTRL_STATUS_IN && !usb_ctrl_connected(&C));
    req(0x21, 0x22, 0x0001, 0, 0);
    CHECK(usb_ctrl_connected(&C));
    CHECK(req(0x21, 0x23, 0xFFFF, 0, 0).kind == USB_CTRL_STATUS_IN); /* SEND_BREAK */
    CHECK(usb_ctrl_connected(&C));

    usb_ctrl_suspend(&C, true); /* suspend: down; resume: up again (DTR still held) */
    CHECK(!usb_ctrl_connected(&C));
    usb_ctrl_suspend(&C, false);
    CHECK(usb_ctrl_connected(&C));

    usb_ctrl_bus_reset(&C); /* USB reset: default state, DTR forgotten */
    CHECK(!usb_ctrl_connected(&C) && C.address == 0 && C.configuration == 0);
    uint8_t zero = 0;
    CHECK(in_is(req(0x80, 8, 0, 0, 1), &zero, 1));
    uint8_t deflt[7] = {0x00, 0xC2, 0x01, 0x00, 0, 0, 8}; /* 115200 8N1 after a reset */
    CHECK(in_is(req(0xA1, 0x21, 0, 0, 7), deflt, 7));

    /* configured again, DTR, then SET_CONFIGURATION 0: down, endpoints closed */
    req(0x00, 9, 1, 0, 0);
    req(0x21, 0x22, 1, 0, 0);
    CHECK(usb_ctrl_connected(&C));
    r = req(0x00, 9, 0, 0, 0);
    CHECK(r.kind == USB_CTRL_STATUS_IN && r.actions == USB_CTRL_ACT_DECONFIGURE);
    CHECK(!usb_ctrl_connected(&C));
}

static void test_status_and_halt(void) {
    fresh(true);
    uint8_t zz[2] = {0, 0}, halted[2] = {1, 0};
    CHECK(in_is(req(0x80, 0, 0, 0, 2), zz, 2));     /* device: bus powered, no wakeup */
    CHECK(in_is(req(0x82, 0, 0, 0x80, 2), zz, 2));  /* EP0 IN */
    CHECK(stalled(req(0x82, 0, 0, 0x82, 2)));       /* not configured: no 0x82 yet */
    CHECK(stalled(req(0x81, 0, 0, 0, 2)));          /* nor interfaces */
    req(0x00, 9, 1, 0, 0);
    CHECK(in_is(req(0x81, 0, 0, 1, 2), zz, 2));
    CHECK(stalled(req(0x81, 0, 0, 2, 2)));          /* interface 2: none */
    uint8_t alt0 = 0;
    CHECK(in_is(req(0x81, 10, 0, 1, 1), &alt0, 1)); /* GET_INTERFACE */
    CHECK(req(0x01, 11, 0, 1, 0).kind == USB_CTRL_STATUS_IN); /* SET_INTERFACE alt 0 */
    CHECK(stalled(req(0x01, 11, 1, 1, 0)));                   /* alt 1: none */

    usb_ctrl_reply_t r = req(0x02, 3, 0, 0x82, 0); /* SET_FEATURE(ENDPOINT_HALT) 0x82 */
    CHECK(r.kind == USB_CTRL_STATUS_IN && r.actions == USB_CTRL_ACT_HALT && r.ep == 0x82);
    CHECK(in_is(req(0x82, 0, 0, 0x82, 2), halted, 2));
    CHECK(in_is(req(0x82, 0, 0, 0x02, 2), zz, 2));
    r = req(0x02, 1, 0, 0x82, 0); /* CLEAR_FEATURE(ENDPOINT_HALT): the toggle reset with it */
    CHECK(r.kind == USB_CTRL_STATUS_IN && r.actions == USB_CTRL_ACT_UNHALT && r.ep == 0x82);
    CHECK(in_is(req(0x82, 0, 0, 0x82, 2), zz, 2));
    CHECK(stalled(req(0x02, 1, 0, 0x03, 0))); /* no endpoint 3 */
    CHECK(stalled(req(0x82, 0, 0, 0x01, 2))); /* 0x01 OUT does not exist either */
}

static void test_refused(void) {
    fresh(true);
    CHECK(stalled(req(0x80, 6, 0x0400, 0, 9)));     /* GET_DESCRIPTOR(interface): none */
    CHECK(stalled(req(0x80, 6, 0x0309, 0, 255)));   /* no string 9 */
    CHECK(stalled(req(0x80, 6, 0x0201, 0, 255)));   /* no configuration index 1 */
    CHECK(stalled(req(0x80, 12, 0, 0, 2)));         /* SYNCH_FRAME to the device */
    CHECK(stalled(req(0x80, 0x55, 0, 0, 8)));       /* an unknown standard request */
    CHECK(stalled(req(0xC0, 0x01, 0, 0, 8)));       /* vendor */
    CHECK(stalled(req(0x00, 5, 200, 0, 0)));        /* address above 127 */
    CHECK(stalled(req(0x00, 9, 2, 0, 0)));          /* configuration 2: none */
    CHECK(stalled(req(0x00, 3, 1, 0, 0)));          /* SET_FEATURE(remote wakeup): none */
    CHECK(stalled(req(0x00, 3, 2, 0, 0)));          /* test mode: not supported */
    CHECK(stalled(req(0x00, 7, 0x0100, 0, 18)));    /* SET_DESCRIPTOR */
    CHECK(stalled(req(0x21, 0x20, 0, 0, 6)));       /* SET_LINE_CODING of 6 bytes */
    CHECK(stalled(req(0x21, 0x20, 0, 1, 7)));       /* CDC requests to the data interface */
    CHECK(stalled(req(0x21, 0x22, 1, 1, 0)));
    CHECK(stalled(req(0x21, 0x99, 0, 0, 0)));       /* an unknown class request */
    CHECK(stalled(req(0x21, 0x22, 1, 0, 2)));       /* SET_CONTROL_LINE_STATE with data */
    CHECK(stalled(req(0x81, 10, 0, 0, 1)));         /* GET_INTERFACE unconfigured */
    CHECK(!usb_ctrl_connected(&C));
    /* OUT data with no SET_LINE_CODING under way, or cut short: the status stage stalls */
    uint8_t junk[7] = {0};
    CHECK(!usb_ctrl_data_out(&C, junk, 7));
    CHECK(req(0x21, 0x20, 0, 0, 7).kind == USB_CTRL_DATA_OUT);
    CHECK(!usb_ctrl_data_out(&C, junk, 3));
    /* a new SETUP ends the SET_LINE_CODING before its data came */
    CHECK(req(0x21, 0x20, 0, 0, 7).kind == USB_CTRL_DATA_OUT);
    req(0x80, 6, 0x0100, 0, 18);
    CHECK(!usb_ctrl_data_out(&C, junk, 7));
    /* an IN request with wLength 0 has no data stage */
    CHECK(req(0x80, 6, 0x0100, 0, 0).kind == USB_CTRL_STATUS_IN);
}

static void test_full_speed(void) {
    fresh(false); /* a full-speed hub: the same device, bulk 64 */
    uint8_t d[USB_CTRL_BUF];
    usb_ctrl_reply_t r = req(0x80, 6, 0x0200, 0, 255);
    CHECK(r.kind == USB_CTRL_DATA_IN && r.len == 67);
    memcpy(d, r.data, r.len);
    CHECK(check_config(d, r.len, 2, 64) == 2);
    r = req(0x80, 6, 0x0700, 0, 255);
    CHECK(r.kind == USB_CTRL_DATA_IN && r.len == 67);
    memcpy(d, r.data, r.len);
    CHECK(check_config(d, r.len, 7, 512) == 2);
    req(0x00, 9, 1, 0, 0);
    CHECK(usb_ctrl_bulk_size(&C) == 64);
}

/* the FlexSPI NOR configuration block as the boot ROM reads it (its bytes, little-endian) */
static void test_flexspi_block(void) {
    const uint8_t *b = (const uint8_t *)&flexspi_nor_config;
    CHECK(sizeof flexspi_nor_config == 512);
    CHECK(memcmp(b, "FCFB", 4) == 0);
    CHECK(b[4] == 0x00 && b[5] == 0x00 && b[6] == 0x01 && b[7] == 'V'); /* V1.0.0 */
    CHECK(b[0x0C] == 1);                 /* read sample clock: loopback from DQS */
    CHECK(b[0x44] == 1 && b[0x45] == 4); /* serial NOR, 4 pads */
    CHECK(b[0x46] == 6);                 /* 100 MHz */
    const uint8_t a1[4] = {0x00, 0x00, 0x80, 0x00};
    CHECK(memcmp(b + 0x50, a1, 4) == 0); /* 8 MiB on A1 */
    /* the read sequence: 0xEB on 1 pad | RADDR 24 on 4; MODE8 0xFF on 4 | DUMMY 4 on 4;
       READ on 4 | STOP; as 16-bit instructions opcode << 10 | pads << 8 | operand */
    const uint8_t lut0[12] = {0xEB, 0x04, 0x18, 0x0A, 0xFF, 0x1E, 0x04, 0x32,
                              0x01, 0x26, 0x00, 0x00};
    CHECK(memcmp(b + 0x80, lut0, 12) == 0);
    bool rest_zero = true;
    for (size_t i = 0x8C; i < 0x1C0; i++) rest_zero = rest_zero && b[i] == 0;
    CHECK(rest_zero); /* no other sequence, no custom LUT */
    const uint8_t page[4] = {0x00, 0x01, 0, 0}, sector[4] = {0x00, 0x10, 0, 0},
                  block[4] = {0x00, 0x00, 0x01, 0};
    CHECK(memcmp(b + 0x1C0, page, 4) == 0);
    CHECK(memcmp(b + 0x1C4, sector, 4) == 0);
    CHECK(b[0x1C8] == 1 && b[0x1C9] == 0); /* IP commands at 30 MHz, non-uniform blocks */
    CHECK(memcmp(b + 0x1D0, block, 4) == 0);
}

int main(void) {
    static const test_case_t tests[] = {
        {"usb_descriptors", test_descriptors},
        {"usb_enumerate_and_open", test_enumerate_and_open},
        {"usb_status_and_halt", test_status_and_halt},
        {"usb_refused_requests_stall", test_refused},
        {"usb_full_speed", test_full_speed},
        {"flexspi_nor_config_block", test_flexspi_block},
    };
    return run_tests("teensy41 port host tests", tests, sizeof tests / sizeof tests[0], NULL);
}
