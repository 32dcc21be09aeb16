/* The USB device's control endpoint logic: descriptors, the standard requests of USB 2.0
 * chapter 9 and the CDC-ACM class requests.  Hardware-free: usb_cdc.c feeds it the SETUP
 * packets the controller received and carries out its replies; tests/test_usb.c feeds it SETUP
 * packets on the host and checks the replies byte for byte.
 *
 * The device: one configuration, CDC-ACM (USB Class Definitions for Communications Devices
 * 1.1 and PSTN120, "Abstract Control Model"):
 *   interface 0  communication class, subclass ACM, protocol 0 (none): notification IN 0x81
 *                (interrupt, 16 bytes, never sent: the firmware has no serial state to report)
 *   interface 1  data class: bulk OUT 0x02, bulk IN 0x82, 512 bytes at high speed (64 at full
 *                speed, the largest a full-speed bulk endpoint may have)
 * Protocol 0 rather than 1 (AT commands): Linux's cdc-acm binds either, and ModemManager's
 * "strict" filter policy (its default) probes an ACM port only when it claims AT commands, so it
 * does not send AT probes into the DAQ protocol (ModemManager's documentation, "Modem filter").
 *
 * VID/PID: 0x1209/0x0001 is pid.codes' test PID ("for testing only, must not be used in a
 * distributed product").  It is a placeholder: replace it before a board leaves the lab. */
#ifndef USB_CTRL_H
#define USB_CTRL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define USB_VID 0x1209u /* pid.codes: open-source projects' vendor ID */
#define USB_PID 0x0001u /* pid.codes test PID: MUST be replaced before distribution */
#define USB_BCD_DEVICE 0x0100u
#define USB_EP0_SIZE 64u
#define USB_BULK_HS 512u
#define USB_BULK_FS 64u
#define USB_NOTIFY_SIZE 16u
#define USB_EP_NOTIFY 1u /* IN 0x81 */
#define USB_EP_DATA 2u   /* OUT 0x02, IN 0x82 */
#define USB_CONFIG_VALUE 1u
#define USB_CTRL_BUF 128u /* the longest reply: the 67-byte configuration descriptor */

/* a SETUP packet, decoded from its 8 little-endian bytes (USB 2.0 table 9-2) */
typedef struct {
    uint8_t bmRequestType;
    uint8_t bRequest;
    uint16_t wValue;
    uint16_t wIndex;
    uint16_t wLength;
} usb_setup_t;

typedef enum {
    USB_CTRL_STALL,     /* stall endpoint 0 (both directions) until the next SETUP */
    USB_CTRL_STATUS_IN, /* no data stage: a zero-length IN packet is the status stage */
    USB_CTRL_DATA_IN,   /* `len` bytes at `data` IN (then a zero-length packet if `zlp`),
                           then a zero-length OUT status stage */
    USB_CTRL_DATA_OUT,  /* `len` bytes OUT into `rx`, then usb_ctrl_data_out, then the IN
                           status stage (or a stall if it returns false) */
} usb_ctrl_kind_t;

/* what the hardware layer does before it primes the status stage */
enum {
    USB_CTRL_ACT_ADDRESS = 1u << 0,     /* DEVICEADDR <- address, deferred to the status stage */
    USB_CTRL_ACT_CONFIGURE = 1u << 1,   /* open the CDC endpoints (bulk size: usb_ctrl_bulk_size) */
    USB_CTRL_ACT_DECONFIGURE = 1u << 2, /* close them */
    USB_CTRL_ACT_HALT = 1u << 3,        /* stall endpoint `ep` */
    USB_CTRL_ACT_UNHALT = 1u << 4,      /* clear its stall and reset its data toggle */
};

typedef struct {
    usb_ctrl_kind_t kind;
    const uint8_t *data; /* DATA_IN: in the state's buffer (RAM the controller can read) */
    uint8_t *rx;         /* DATA_OUT: likewise */
    uint16_t len;
    bool zlp;
    uint8_t actions;
    uint8_t ep; /* HALT, UNHALT: endpoint address (0x02, 0x81, 0x82) */
} usb_ctrl_reply_t;

typedef struct {
    bool high_speed;
    bool suspended;
    uint8_t address;
    uint8_t configuration;
    uint16_t line_state; /* SET_CONTROL_LINE_STATE's wValue: bit 0 DTR, bit 1 RTS */
    uint8_t line_coding[7];
    uint8_t halted;      /* bit 0: 0x81, bit 1: 0x02, bit 2: 0x82 */
    usb_setup_t pending; /* the request whose OUT data stage is under way */
    _Alignas(32) uint8_t buf[USB_CTRL_BUF];
} usb_ctrl_t;

void usb_ctrl_init(usb_ctrl_t *c);
void usb_ctrl_bus_reset(usb_ctrl_t *c); /* back to the default state: address 0, unconfigured */
void usb_ctrl_set_speed(usb_ctrl_t *c, bool high_speed);
void usb_ctrl_suspend(usb_ctrl_t *c, bool suspended);
usb_ctrl_reply_t usb_ctrl_setup(usb_ctrl_t *c, const uint8_t raw[8]);
bool usb_ctrl_data_out(usb_ctrl_t *c, const uint8_t *data, size_t len);
bool usb_ctrl_connected(const usb_ctrl_t *c); /* configured, DTR held, not suspended */
uint16_t usb_ctrl_bulk_size(const usb_ctrl_t *c);
void usb_setup_parse(usb_setup_t *s, const uint8_t raw[8]);

/* Descriptor `type` (1 device, 2 configuration, 3 string, 6 device qualifier, 7 other-speed
 * configuration) number `index` for a device at `high_speed`, written to out; its length, or 0
 * when there is none (or it does not fit in max). */
size_t usb_ctrl_descriptor(uint8_t type, uint8_t index, bool high_speed, uint8_t *out, size_t max);

#endif
