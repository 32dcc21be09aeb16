/* The control endpoint logic of the CDC-ACM device (usb_ctrl.h).  Hardware-free C11.
 *
 * Sources: USB 2.0 specification chapter 9 (requests, table 9-4 codes, descriptors tables 9-8
 * to 9-13, device qualifier 9.6.2, other-speed configuration 9.6.4); USB CDC 1.1 (functional
 * descriptors 5.2.3: header, call management, ACM, union; class codes 4.2 to 4.5) and PSTN120
 * (SET_LINE_CODING 0x20, GET_LINE_CODING 0x21, SET_CONTROL_LINE_STATE 0x22, SEND_BREAK 0x23; the
 * 7-byte line coding).  Written for this project; no code is taken from another stack. */
#include "usb_ctrl.h"

#include <string.h>

/* bRequest (USB 2.0 table 9-4) */
#define REQ_GET_STATUS 0u
#define REQ_CLEAR_FEATURE 1u
#define REQ_SET_FEATURE 3u
#define REQ_SET_ADDRESS 5u
#define REQ_GET_DESCRIPTOR 6u
#define REQ_GET_CONFIGURATION 8u
#define REQ_SET_CONFIGURATION 9u
#define REQ_GET_INTERFACE 10u
#define REQ_SET_INTERFACE 11u
#define FEATURE_ENDPOINT_HALT 0u
/* CDC PSTN class requests */
#define CDC_SET_LINE_CODING 0x20u
#define CDC_GET_LINE_CODING 0x21u
#define CDC_SET_CONTROL_LINE_STATE 0x22u
#define CDC_SEND_BREAK 0x23u

#define DESC_DEVICE 1u
#define DESC_CONFIGURATION 2u
#define DESC_STRING 3u
#define DESC_INTERFACE 4u
#define DESC_ENDPOINT 5u
#define DESC_QUALIFIER 6u
#define DESC_OTHER_SPEED 7u
#define DESC_CS_INTERFACE 0x24u

#define LO(x) ((uint8_t)((x) & 0xFFu))
#define HI(x) ((uint8_t)(((x) >> 8) & 0xFFu))

#define CONFIG_TOTAL 67u /* 9 + (9 + 5 + 5 + 4 + 5 + 7) + (9 + 7 + 7) */
#define N_INTERFACES 2u

static const uint8_t device_desc[18] = {
    18, DESC_DEVICE, LO(0x0200u), HI(0x0200u), /* bcdUSB 2.00 */
    0x02, 0x00, 0x00,                          /* class: CDC (at interface level its subclass) */
    USB_EP0_SIZE, LO(USB_VID), HI(USB_VID), LO(USB_PID), HI(USB_PID),
    LO(USB_BCD_DEVICE), HI(USB_BCD_DEVICE), 1, 2, 3, /* iManufacturer, iProduct, iSerialNumber */
    1,                                               /* bNumConfigurations */
};

static const char *const strings[] = {
    NULL, /* 0: the language IDs */
    "gripperd",
    "gripperd-daq",
    "0001", /* the serial number: one board so far; set it per board if there are more */
};

/* The configuration at one speed: bulk 512 at high speed, 64 at full speed; the notification
 * endpoint polled every 16 ms (high speed: 2^(8-1) microframes; full speed: 16 frames). */
static size_t config_desc(uint8_t *o, bool high_speed, uint8_t type) {
    const uint16_t bulk = high_speed ? USB_BULK_HS : USB_BULK_FS;
    const uint8_t interval = high_speed ? 8u : 16u;
    const uint8_t d[CONFIG_TOTAL] = {
        /* configuration */
        9, type, LO(CONFIG_TOTAL), HI(CONFIG_TOTAL), N_INTERFACES, USB_CONFIG_VALUE, 0,
        0x80,                  /* bus powered, no remote wakeup */
        250,                   /* 500 mA, a USB 2.0 port's most: the Teensy's own draw
                                  (about 100 mA) plus whatever the board takes from VUSB */
        /* interface 0: communication class (0x02), ACM (0x02), protocol none (0x00) */
        9, DESC_INTERFACE, 0, 0, 1, 0x02, 0x02, 0x00, 0,
        /* CDC header: bcdCDC 1.10 */
        5, DESC_CS_INTERFACE, 0x00, 0x10, 0x01,
        /* call management: no call management, data interface 1 */
        5, DESC_CS_INTERFACE, 0x01, 0x00, 1,
        /* ACM: line coding and serial state requests (bit 1) */
        4, DESC_CS_INTERFACE, 0x02, 0x02,
        /* union: master 0, slave 1 */
        5, DESC_CS_INTERFACE, 0x06, 0, 1,
        /* notification IN 0x81, interrupt */
        7, DESC_ENDPOINT, 0x80u | USB_EP_NOTIFY, 0x03, LO(USB_NOTIFY_SIZE), HI(USB_NOTIFY_SIZE),
        interval,
        /* interface 1: data class (0x0A) */
        9, DESC_INTERFACE, 1, 0, 2, 0x0A, 0x00, 0x00, 0,
        /* bulk OUT 0x02, bulk IN 0x82 */
        7, DESC_ENDPOINT, USB_EP_DATA, 0x02, LO(bulk), HI(bulk), 0,
        7, DESC_ENDPOINT, 0x80u | USB_EP_DATA, 0x02, LO(bulk), HI(bulk), 0,
    };
    memcpy(o, d, sizeof d);
    return sizeof d;
}

size_t usb_ctrl_descriptor(uint8_t type, uint8_t index, bool high_speed, uint8_t *out, size_t max) {
    switch (type) {
    case DESC_DEVICE:
        if (index != 0 || max < sizeof device_desc) return 0;
        memcpy(out, device_desc, sizeof device_desc);
        return sizeof device_desc;
    case DESC_QUALIFIER: /* the device at the other speed: the same class, EP0 size, configs */
        if (index != 0 || max < 10) return 0;
        out[0] = 10;
        out[1] = DESC_QUALIFIER;
        out[2] = device_desc[2];
        out[3] = device_desc[3];
        out[4] = device_desc[4];
        out[5] = device_desc[5];
        out[6] = device_desc[6];
        out[7] = device_desc[7];
        out[8] = device_desc[17];
        out[9] = 0;
        return 10;
    case DESC_CONFIGURATION:
    case DESC_OTHER_SPEED:
        if (index != 0 || max < CONFIG_TOTAL) return 0;
        return config_desc(out, (type == DESC_CONFIGURATION) == high_speed, type);
    case DESC_STRING:
        if (index == 0) {
            if (max < 4) return 0;
            out[0] = 4;
            out[1] = DESC_STRING;
            out[2] = LO(0x0409u); /* English (United States) */
            out[3] = HI(0x0409u);
            return 4;
        }
        if (index < sizeof strings / sizeof strings[0]) {
            size_t n = strlen(strings[index]);
            if (2u + 2u * n > max || 2u + 2u * n > 255u) return 0;
            out[0] = (uint8_t)(2u + 2u * n);
            out[1] = DESC_STRING;
            for (size_t i = 0; i < n; i++) { /* ASCII to UTF-16LE */
                out[2u + 2u * i] = (uint8_t)strings[index][i];
                out[3u + 2u * i] = 0;
            }
            return 2u + 2u * n;
        }
        return 0;
    default:
        return 0;
    }
}

void usb_setup_parse(usb_setup_t *s, const uint8_t raw[8]) {
    s->bmRequestType = raw[0];
    s->bRequest = raw[1];
    s->wValue = (uint16_t)(raw[2] | (raw[3] << 8));
    s->wIndex = (uint16_t)(raw[4] | (raw[5] << 8));
    s->wLength = (uint16_t)(raw[6] | (raw[7] << 8));
}

void usb_ctrl_init(usb_ctrl_t *c) {
    memset(c, 0, sizeof *c);
    usb_ctrl_bus_reset(c);
}

void usb_ctrl_bus_reset(usb_ctrl_t *c) {
    static const uint8_t default_coding[7] = {0x00, 0xC2, 0x01, 0x00, 0, 0, 8}; /* 115200 8N1 */
    c->address = 0;
    c->configuration = 0;
    c->line_state = 0;
    c->halted = 0;
    c->suspended = false;
    memcpy(c->line_coding, default_coding, sizeof c->line_coding);
    memset(&c->pending, 0, sizeof c->pending);
}

void usb_ctrl_set_speed(usb_ctrl_t *c, bool high_speed) { c->high_speed = high_speed; }
void usb_ctrl_suspend(usb_ctrl_t *c, bool suspended) { c->suspended = suspended; }

bool usb_ctrl_connected(const usb_ctrl_t *c) {
    return c->configuration != 0 && (c->line_state & 1u) && !c->suspended;
}

uint16_t usb_ctrl_bulk_size(const usb_ctrl_t *c) {
    return c->high_speed ? USB_BULK_HS : USB_BULK_FS;
}

/* the halt bit of an endpoint address, 0 for EP0 (never halted by request), -1 for none */
static int halt_bit(const usb_ctrl_t *c, uint16_t ep) {
    if (ep == 0x00u || ep == 0x80u) return 0;
    if (c->configuration == 0) return -1;
    switch (ep) {
    case 0x80u | USB_EP_NOTIFY: return 1 << 0;
    case USB_EP_DATA: return 1 << 1;
    case 0x80u | USB_EP_DATA: return 1 << 2;
    default: return -1;
    }
}

static usb_ctrl_reply_t stall(void) {
    usb_ctrl_reply_t r = {USB_CTRL_STALL, NULL, NULL, 0, false, 0, 0};
    return r;
}

static usb_ctrl_reply_t status_in(uint8_t actions, uint8_t ep) {
    usb_ctrl_reply_t r = {USB_CTRL_STATUS_IN, NULL, NULL, 0, false, actions, ep};
    return r;
}

/* n bytes already in c->buf, cut to the host's wLength */
static usb_ctrl_reply_t data_in(usb_ctrl_t *c, const usb_setup_t *s, size_t n) {
    if (s->wLength == 0) return status_in(0, 0); /* no data stage asked for */
    usb_ctrl_reply_t r = {USB_CTRL_DATA_IN, c->buf, NULL, 0, false, 0, 0};
    r.len = (uint16_t)(n < s->wLength ? n : s->wLength);
    /* shorter than asked and a whole number of packets: a zero-length packet ends it */
    r.zlp = r.len < s->wLength && r.len % USB_EP0_SIZE == 0;
    return r;
}

static usb_ctrl_reply_t standard(usb_ctrl_t *c, const usb_setup_t *s) {
    const uint8_t recipient = s->bmRequestType & 0x1Fu;
    const bool in = (s->bmRequestType & 0x80u) != 0;
    if (!in && s->wLength != 0) return stall(); /* no standard request here takes OUT data */
    switch (s->bRequest) {
    case REQ_GET_STATUS: {
        if (!in || s->wValue != 0) return stall();
        c->buf[0] = 0; /* device: bus powered, no remote wakeup; interface: reserved */
        c->buf[1] = 0;
        if (recipient == 1 && (c->configuration == 0 || s->wIndex >= N_INTERFACES)) return stall();
        if (recipient == 2) {
            int b = halt_bit(c, s->wIndex);
            if (b < 0) return stall();
            c->buf[0] = (c->halted & b) ? 1u : 0u;
        } else if (recipient > 2) {
            return stall();
        }
        return data_in(c, s, 2);
    }
    case REQ_CLEAR_FEATURE:
    case REQ_SET_FEATURE: {
        /* only ENDPOINT_HALT: no remote wakeup, no test modes */
        if (in || recipient != 2 || s->wValue != FEATURE_ENDPOINT_HALT) return stall();
        int b = halt_bit(c, s->wIndex);
        if (b < 0) return stall();
        if (b == 0) return status_in(0, 0); /* EP0: nothing to do */
        bool set = s->bRequest == REQ_SET_FEATURE;
        if (set)
            c->halted = (uint8_t)(c->halted | b);
        else
            c->halted = (uint8_t)(c->halted & ~b);
        return status_in(set ? USB_CTRL_ACT_HALT : USB_CTRL_ACT_UNHALT, (uint8_t)s->wIndex);
    }
    case REQ_SET_ADDRESS:
        if (in || recipient != 0 || s->wValue > 127u || s->wIndex != 0 || c->configuration)
            return stall();
        c->address = (uint8_t)s->wValue;
        return status_in(USB_CTRL_ACT_ADDRESS, 0);
    case REQ_GET_DESCRIPTOR: {
        if (!in || recipient != 0) return stall();
        size_t n = usb_ctrl_descriptor(HI(s->wValue), LO(s->wValue), c->high_speed, c->buf,
                                       sizeof c->buf);
        if (n == 0) return stall();
        return data_in(c, s, n);
    }
    case REQ_GET_CONFIGURATION:
        if (!in || recipient != 0) return stall();
        c->buf[0] = c->configuration;
        return data_in(c, s, 1);
    case REQ_SET_CONFIGURATION:
        if (in || recipient != 0 || s->wValue > USB_CONFIG_VALUE) return stall();
        c->halted = 0;
        c->configuration = (uint8_t)s->wValue;
        if (c->configuration == 0) {
            c->line_state = 0;
            return status_in(USB_CTRL_ACT_DECONFIGURE, 0);
        }
        return status_in(USB_CTRL_ACT_CONFIGURE, 0);
    case REQ_GET_INTERFACE:
        if (!in || recipient != 1 || c->configuration == 0 || s->wIndex >= N_INTERFACES)
            return stall();
        c->buf[0] = 0; /* one alternate setting each */
        return data_in(c, s, 1);
    case REQ_SET_INTERFACE:
        if (in || recipient != 1 || c->configuration == 0 || s->wIndex >= N_INTERFACES ||
            s->wValue != 0)
            return stall();
        return status_in(0, 0);
    default:
        return stall(); /* SET_DESCRIPTOR, SYNCH_FRAME and anything else */
    }
}

static usb_ctrl_reply_t cdc(usb_ctrl_t *c, const usb_setup_t *s) {
    /* to the communication interface only */
    if ((s->bmRequestType & 0x1Fu) != 1 || s->wIndex != 0) return stall();
    const bool in = (s->bmRequestType & 0x80u) != 0;
    switch (s->bRequest) {
    case CDC_SET_LINE_CODING:
        if (in || s->wLength != sizeof c->line_coding) return stall();
        c->pending = *s;
        {
            usb_ctrl_reply_t r = {USB_CTRL_DATA_OUT, NULL, c->buf, 7, false, 0, 0};
            return r;
        }
    case CDC_GET_LINE_CODING:
        if (!in) return stall();
        memcpy(c->buf, c->line_coding, sizeof c->line_coding);
        return data_in(c, s, sizeof c->line_coding);
    case CDC_SET_CONTROL_LINE_STATE:
        if (in || s->wLength != 0) return stall();
        c->line_state = s->wValue & 3u;
        return status_in(0, 0);
    case CDC_SEND_BREAK:
        if (in || s->wLength != 0) return stall();
        return status_in(0, 0); /* no line to break */
    default:
        return stall();
    }
}

usb_ctrl_reply_t usb_ctrl_setup(usb_ctrl_t *c, const uint8_t raw[8]) {
    usb_setup_t s;
    usb_setup_parse(&s, raw);
    memset(&c->pending, 0, sizeof c->pending); /* a SETUP ends any control transfer under way */
    switch ((s.bmRequestType >> 5) & 3u) {
    case 0: return standard(c, &s);
    case 1: return cdc(c, &s);
    default: return stall(); /* vendor and reserved */
    }
}

bool usb_ctrl_data_out(usb_ctrl_t *c, const uint8_t *data, size_t len) {
    const usb_setup_t p = c->pending;
    memset(&c->pending, 0, sizeof c->pending);
    if (p.bmRequestType == 0x21u && p.bRequest == CDC_SET_LINE_CODING &&
        len == sizeof c->line_coding) {
        memcpy(c->line_coding, data, len); /* kept for GET_LINE_CODING, otherwise ignored */
        return true;
    }
    return false;
}
