/* The USB CDC-ACM device on the i.MX RT1062's USB OTG1 controller (usb_cdc.h is the contract,
 * usb_ctrl.c the descriptors and requests, docs/firmware.md what has and has not been checked).
 *
 * The controller is the ChipIdea high-speed device controller of IMXRT1060RM chapter "Universal
 * Serial Bus Controller (USB)": endpoint queue heads (dQH, 64 bytes each, OUT then IN per
 * endpoint, the list 2 KB aligned at ENDPTLISTADDR) point to transfer descriptors (dTD, 32 bytes
 * aligned) that name the data buffers; software primes an endpoint (ENDPTPRIME), the controller
 * runs the packets and retires the dTD (its Active bit cleared, remaining length written back).
 * SETUP packets land in EP0's dQH and are flagged in ENDPTSETUPSTAT.  The facts used here (the
 * register map, the dQH/dTD layouts, the bring-up, bus-reset, setup-tripwire and priming
 * sequences, USBADRA) come from that chapter, checked against two public drivers of the same
 * controller: the Teensy 4 core library (teensy4/usb.c) and TinyUSB (src/portable/chipidea/
 * ci_hs/dcd_ci_hs.c).  The code is this project's own.
 *
 * Polled, no interrupt: usb_cdc_task runs in the main loop and the sample ISR stays the only
 * interrupt.  The controller answers every packet by itself (NAK while nothing is primed, ACK,
 * data toggles, retries); software only has to react within the USB's request timeouts, which
 * are milliseconds (a bus reset lasts at least 10 ms, SET_ADDRESS allows 2 ms, a control
 * request 500 ms), while one pass of the main loop takes microseconds.
 *
 * One dTD at a time per endpoint direction (the reference manual's "link list is empty" case,
 * no tripwire for appending): bulk IN alternates two 2 KB buffers (one in the controller, one
 * filling), bulk OUT alternates two 512-byte buffers (one primed, one being read).
 *
 * Memory: the dQHs, dTDs and buffers are ordinary .bss in OCRAM2, which the controller reaches
 * as a bus master.  The port does not enable the Cortex-M7's data cache (docs/firmware.md), so
 * no cache maintenance is needed; a DSB orders the descriptor writes before each prime. */
#include "usb_cdc.h"

#include <string.h>

#include "imxrt1062.h"
#include "usb_ctrl.h"

#define N_EP 8u /* the controller's endpoints (0..7): the dQH list covers all of them */
#define TX_BUF 2048u
#define RX_BUF USB_BULK_HS
#define SPIN 100000u /* bound of every register wait: a dead controller must not hang the loop */

/* dTD (IMXRT1060RM "Endpoint Transfer Descriptor (dTD)"): next (bit 0: terminate), token
 * (bits 30:16 total bytes, 15 interrupt on complete, 7 active, 6 halted, 5 buffer error,
 * 3 transaction error), five 4 KB page pointers (the first with its byte offset). */
typedef struct {
    volatile uint32_t next;
    volatile uint32_t token;
    volatile uint32_t page[5];
    uint32_t unused;
} dtd_t;

/* dQH ("Endpoint Queue Head"): capabilities (bits 26:16 max packet, 15 interrupt on setup,
 * 29 zero-length termination disabled), current dTD, the transfer overlay (next, token,
 * pages), the 8-byte setup buffer, padding to 64. */
typedef struct {
    volatile uint32_t caps;
    volatile uint32_t current;
    volatile uint32_t next;
    volatile uint32_t token;
    volatile uint32_t page[5];
    uint32_t reserved;
    volatile uint32_t setup[2];
    uint32_t unused[4];
} dqh_t;

_Static_assert(sizeof(dtd_t) == 32, "a dTD is 32 bytes");
_Static_assert(sizeof(dqh_t) == 64, "a dQH is 64 bytes");

#define DTD_TERMINATE 1u
#define DTD_ACTIVE (1u << 7)
#define DTD_ERRORS ((1u << 6) | (1u << 5) | (1u << 3))
#define DTD_IOC (1u << 15)
#define DTD_BYTES(token) (((token) >> 16) & 0x7FFFu)
#define QH_MAXPKT(n) ((uint32_t)(n) << 16)
#define QH_IOS (1u << 15)
#define QH_ZLT_OFF (1u << 29) /* zero-length packets are software's business (below) */

static _Alignas(2048) dqh_t dqh[2u * N_EP]; /* [2n] OUT, [2n + 1] IN */
static _Alignas(32) dtd_t ep0_in[2];        /* data (+ a zero-length packet), or the IN status */
static _Alignas(32) dtd_t ep0_out;          /* OUT data, or the OUT status */
static _Alignas(32) dtd_t tx_dtd[2];        /* data + a zero-length packet when it ends a packet */
static _Alignas(32) dtd_t rx_dtd[2];
static _Alignas(32) uint8_t tx_buf[2][TX_BUF];
static _Alignas(32) uint8_t rx_buf[2][RX_BUF];

static usb_ctrl_t ctrl;
static bool ep0_wait_out;    /* an OUT data stage is primed */
static uint16_t ep0_out_len; /* its length */

static uint16_t tx_len[2];
static uint8_t tx_fill;       /* the buffer write() fills */
static bool tx_busy;          /* the other one is in the controller */
static uint16_t rx_len[2], rx_pos[2];
static uint32_t rx_size;      /* the length of the primed dTD: one packet */
static bool rx_full[2];       /* received, not yet read to the end */
static bool rx_primed;        /* rx_buf[rx_prime] is in the controller */
static uint8_t rx_prime, rx_read;
static bool configured;

static inline void dsb(void) { __asm__ volatile("dsb" ::: "memory"); }

static bool spin_while(volatile uint32_t *reg, uint32_t mask) {
    for (uint32_t i = 0; i < SPIN; i++)
        if (!(*reg & mask)) return true;
    return false;
}

static void dtd_fill(dtd_t *t, const void *buf, uint32_t len, const dtd_t *next) {
    uint32_t a = (uint32_t)(uintptr_t)buf;
    t->next = next ? (uint32_t)(uintptr_t)next : DTD_TERMINATE;
    t->page[0] = a;
    for (uint32_t i = 1; i < 5; i++) t->page[i] = (a & ~0xFFFu) + 0x1000u * i;
    t->token = (len << 16) | DTD_IOC | DTD_ACTIVE;
}

/* the endpoint has nothing primed: hand it `first` (IMXRT1060RM "Executing a Transfer
 * Descriptor", the case of an empty list) */
static void ep_prime(uint32_t ep, bool in, const dtd_t *first) {
    dqh_t *q = &dqh[2u * ep + (in ? 1u : 0u)];
    q->next = (uint32_t)(uintptr_t)first;
    q->token = 0; /* clear Active and Halted of the overlay */
    dsb();
    USB1_ENDPTPRIME = USB_EP_BIT(ep, in);
}

static void ep_flush(uint32_t mask) {
    for (int tries = 0; tries < 8; tries++) { /* refused while a packet is under way: repeat */
        USB1_ENDPTFLUSH = mask;
        (void)spin_while(&USB1_ENDPTFLUSH, mask);
        if (!(USB1_ENDPTSTAT & mask)) return;
    }
}

static void qh_init(uint32_t ep, bool in, uint32_t maxpkt, uint32_t extra) {
    dqh_t *q = &dqh[2u * ep + (in ? 1u : 0u)];
    memset((void *)q, 0, sizeof *q);
    q->caps = QH_MAXPKT(maxpkt) | QH_ZLT_OFF | extra;
    q->next = DTD_TERMINATE;
}

/* ---------------------------------------------------------------- bulk data */
static void data_reset(void) {
    tx_len[0] = tx_len[1] = 0;
    tx_fill = 0;
    tx_busy = false;
    rx_len[0] = rx_len[1] = rx_pos[0] = rx_pos[1] = 0;
    rx_full[0] = rx_full[1] = false;
    rx_primed = false;
    rx_prime = rx_read = 0;
}

static void data_close(void) {
    ep_flush(USB_EP_BIT(USB_EP_NOTIFY, true) | USB_EP_BIT(USB_EP_DATA, false) |
             USB_EP_BIT(USB_EP_DATA, true));
    /* an unused direction must not be left as a control endpoint (IMXRT1060RM ENDPTCTRLn) */
    USB1_ENDPTCTRL(USB_EP_NOTIFY) = USB_ENDPTCTRL_TXT(2) | USB_ENDPTCTRL_RXT(2);
    USB1_ENDPTCTRL(USB_EP_DATA) = USB_ENDPTCTRL_TXT(2) | USB_ENDPTCTRL_RXT(2);
    configured = false;
    data_reset();
}

static void data_open(void) {
    data_close();
    uint32_t bulk = usb_ctrl_bulk_size(&ctrl);
    qh_init(USB_EP_NOTIFY, true, USB_NOTIFY_SIZE, 0);
    qh_init(USB_EP_DATA, false, bulk, 0);
    qh_init(USB_EP_DATA, true, bulk, 0);
    USB1_ENDPTCTRL(USB_EP_NOTIFY) = USB_ENDPTCTRL_TXE | USB_ENDPTCTRL_TXR | USB_ENDPTCTRL_TXT(3) |
                                    USB_ENDPTCTRL_RXT(2);
    USB1_ENDPTCTRL(USB_EP_DATA) = USB_ENDPTCTRL_TXE | USB_ENDPTCTRL_TXR | USB_ENDPTCTRL_TXT(2) |
                                  USB_ENDPTCTRL_RXE | USB_ENDPTCTRL_RXR | USB_ENDPTCTRL_RXT(2);
    configured = true;
}

static void rx_service(void) {
    if (!configured) return;
    if (rx_primed && !(rx_dtd[rx_prime].token & DTD_ACTIVE)) {
        uint32_t tok = rx_dtd[rx_prime].token;
        uint32_t got = (tok & DTD_ERRORS) ? 0u : rx_size - DTD_BYTES(tok);
        rx_primed = false;
        if (got) {
            rx_len[rx_prime] = (uint16_t)got;
            rx_pos[rx_prime] = 0;
            rx_full[rx_prime] = true;
            rx_prime ^= 1u;
        }
    }
    if (!rx_primed && !rx_full[rx_prime]) {
        /* one packet per dTD: a dTD ends on a full or a short packet, so each packet the host
           sends is readable at once (at full speed too, where a packet is 64 bytes) */
        rx_size = usb_ctrl_bulk_size(&ctrl);
        dtd_fill(&rx_dtd[rx_prime], rx_buf[rx_prime], rx_size, NULL);
        ep_prime(USB_EP_DATA, false, &rx_dtd[rx_prime]);
        rx_primed = true;
    }
}

static void tx_service(void) {
    if (!configured) return;
    uint8_t inflight = tx_fill ^ 1u;
    if (tx_busy) {
        /* done when the last dTD of the transfer is retired (an error too: that data is lost
           with a link that is failing anyway) */
        const dtd_t *last = tx_dtd[0].next == DTD_TERMINATE ? &tx_dtd[0] : &tx_dtd[1];
        if (last->token & DTD_ACTIVE) return;
        tx_len[inflight] = 0;
        tx_busy = false;
    }
    uint16_t n = tx_len[tx_fill];
    if (n == 0) return;
    /* a transfer that ends on a packet boundary is followed by a zero-length packet, so that
       the host's read completes now and does not wait for the next frame */
    bool zlp = n % usb_ctrl_bulk_size(&ctrl) == 0;
    if (zlp) dtd_fill(&tx_dtd[1], NULL, 0, NULL);
    dtd_fill(&tx_dtd[0], tx_buf[tx_fill], n, zlp ? &tx_dtd[1] : NULL);
    ep_prime(USB_EP_DATA, true, &tx_dtd[0]);
    tx_busy = true;
    tx_fill ^= 1u;
}

/* ---------------------------------------------------------------- control endpoint */
static void ep0_stall(void) {
    USB1_ENDPTCTRL(0) = USB1_ENDPTCTRL(0) | USB_ENDPTCTRL_TXS | USB_ENDPTCTRL_RXS;
}

static void ep0_status_in(void) {
    dtd_fill(&ep0_in[0], NULL, 0, NULL);
    ep_prime(0, true, &ep0_in[0]);
}

static void apply(const usb_ctrl_reply_t *r) {
    if (r->actions & USB_CTRL_ACT_ADDRESS) /* taken by the controller after the IN status */
        USB1_DEVICEADDR = USB_DEVICEADDR_USBADR(ctrl.address) | USB_DEVICEADDR_USBADRA;
    if (r->actions & USB_CTRL_ACT_DECONFIGURE) data_close();
    if (r->actions & USB_CTRL_ACT_CONFIGURE) data_open();
    if (r->actions & (USB_CTRL_ACT_HALT | USB_CTRL_ACT_UNHALT)) {
        uint32_t ep = r->ep & 0x7Fu;
        bool in = (r->ep & 0x80u) != 0;
        uint32_t s = in ? USB_ENDPTCTRL_TXS : USB_ENDPTCTRL_RXS;
        uint32_t t = in ? USB_ENDPTCTRL_TXR : USB_ENDPTCTRL_RXR;
        if (r->actions & USB_CTRL_ACT_HALT)
            USB1_ENDPTCTRL(ep) = USB1_ENDPTCTRL(ep) | s;
        else
            USB1_ENDPTCTRL(ep) = (USB1_ENDPTCTRL(ep) & ~s) | t;
    }
}

static void ep0_setup(void) {
    uint8_t raw[8];
    /* the setup tripwire (USBMODE.SLOM set): copy until no new SETUP overwrote the buffer */
    for (uint32_t i = 0; i < SPIN; i++) {
        USB1_USBCMD = USB1_USBCMD | USB_USBCMD_SUTW;
        uint32_t w0 = dqh[0].setup[0], w1 = dqh[0].setup[1];
        memcpy(raw, &w0, 4);
        memcpy(raw + 4, &w1, 4);
        if (USB1_USBCMD & USB_USBCMD_SUTW) break;
    }
    USB1_USBCMD = USB1_USBCMD & ~USB_USBCMD_SUTW;
    USB1_ENDPTSETUPSTAT = 1u;
    (void)spin_while(&USB1_ENDPTSETUPSTAT, 1u);
    /* a new SETUP ends the previous control transfer: cancel whatever it left primed */
    ep_flush(USB_EP_BIT(0, false) | USB_EP_BIT(0, true));
    ep0_wait_out = false;

    usb_ctrl_set_speed(&ctrl, (USB1_PORTSC1 & USB_PORTSC1_HSP) != 0);
    usb_ctrl_reply_t r = usb_ctrl_setup(&ctrl, raw);
    switch (r.kind) {
    case USB_CTRL_STALL:
        ep0_stall();
        break;
    case USB_CTRL_STATUS_IN:
        apply(&r); /* SET_ADDRESS: DEVICEADDR before the status stage is primed */
        ep0_status_in();
        break;
    case USB_CTRL_DATA_IN:
        if (r.zlp) dtd_fill(&ep0_in[1], NULL, 0, NULL);
        dtd_fill(&ep0_in[0], r.data, r.len, r.zlp ? &ep0_in[1] : NULL);
        ep_prime(0, true, &ep0_in[0]);
        dtd_fill(&ep0_out, NULL, 0, NULL); /* the host's zero-length OUT status */
        ep_prime(0, false, &ep0_out);
        break;
    case USB_CTRL_DATA_OUT:
        dtd_fill(&ep0_out, r.rx, r.len, NULL);
        ep_prime(0, false, &ep0_out);
        ep0_out_len = r.len;
        ep0_wait_out = true;
        break;
    }
}

static void ep0_service(void) {
    if (!ep0_wait_out || (ep0_out.token & DTD_ACTIVE)) return;
    ep0_wait_out = false;
    uint32_t tok = ep0_out.token;
    size_t got = (tok & DTD_ERRORS) ? 0u : (size_t)(ep0_out_len - DTD_BYTES(tok));
    if ((tok & DTD_ERRORS) == 0 && usb_ctrl_data_out(&ctrl, ctrl.buf, got))
        ep0_status_in();
    else
        ep0_stall();
}

/* ---------------------------------------------------------------- bring-up, bus reset */
static void ep0_init(void) {
    memset((void *)dqh, 0, sizeof dqh);
    for (uint32_t i = 0; i < 2u * N_EP; i++) dqh[i].next = DTD_TERMINATE;
    qh_init(0, false, USB_EP0_SIZE, QH_IOS);
    qh_init(0, true, USB_EP0_SIZE, 0);
}

static void controller_start(void) {
    USB1_USBCMD = USB1_USBCMD & ~USB_USBCMD_RS; /* detach */
    USB1_USBCMD = USB1_USBCMD | USB_USBCMD_RST;
    (void)spin_while(&USB1_USBCMD, USB_USBCMD_RST);
    /* device mode right after the reset; setup lockout off: the tripwire reads SETUPs */
    USB1_USBMODE = USB_USBMODE_CM_DEVICE | USB_USBMODE_SLOM;
    ep0_init();
    ep0_wait_out = false;
    configured = false;
    data_reset();
    usb_ctrl_init(&ctrl);
    USB1_ENDPTLISTADDR = (uint32_t)(uintptr_t)dqh;
    USB1_USBINTR = 0; /* polled */
    USB1_USBSTS = USB1_USBSTS;
    USB1_USBCMD = (USB1_USBCMD & ~USB_USBCMD_ITC_MASK) | USB_USBCMD_RS; /* attach (D+ pull-up) */
}

/* IMXRT1060RM "Bus Reset": clear the setup and completion flags, wait for primes to settle,
 * flush every endpoint, all while the host still drives the reset (PORTSC1.PR); later than
 * that the manual's remedy is a controller reset. */
static void bus_reset(void) {
    USB1_ENDPTSETUPSTAT = USB1_ENDPTSETUPSTAT;
    USB1_ENDPTCOMPLETE = USB1_ENDPTCOMPLETE;
    (void)spin_while(&USB1_ENDPTPRIME, 0xFFFFFFFFu);
    USB1_ENDPTFLUSH = 0xFFFFFFFFu;
    (void)spin_while(&USB1_ENDPTFLUSH, 0xFFFFFFFFu);
    if (!(USB1_PORTSC1 & USB_PORTSC1_PR)) {
        controller_start();
        return;
    }
    USB1_DEVICEADDR = 0;
    data_close();
    ep0_init();
    ep0_wait_out = false;
    usb_ctrl_bus_reset(&ctrl);
}

void usb_cdc_init(void) {
    /* PLL3 (PLL_USB1) at 480 MHz, locked, not bypassed, its clocks to the PHY (IMXRT1060RM
       CCM_ANALOG_PLL_USB1; the same order as the Teensy 4 core's usb_pll_start) */
    for (uint32_t i = 0; i < SPIN; i++) {
        uint32_t p = CCM_ANALOG_PLL_USB1;
        if (p & CCM_ANALOG_PLL_USB1_DIV_SELECT) {
            CCM_ANALOG_PLL_USB1_SET = CCM_ANALOG_PLL_USB1_BYPASS;
            CCM_ANALOG_PLL_USB1_CLR = CCM_ANALOG_PLL_USB1_POWER | CCM_ANALOG_PLL_USB1_DIV_SELECT |
                                      CCM_ANALOG_PLL_USB1_ENABLE | CCM_ANALOG_PLL_USB1_EN_USB_CLKS;
        } else if (!(p & CCM_ANALOG_PLL_USB1_ENABLE)) {
            CCM_ANALOG_PLL_USB1_SET = CCM_ANALOG_PLL_USB1_ENABLE;
        } else if (!(p & CCM_ANALOG_PLL_USB1_POWER)) {
            CCM_ANALOG_PLL_USB1_SET = CCM_ANALOG_PLL_USB1_POWER;
        } else if (!(p & CCM_ANALOG_PLL_USB1_LOCK)) {
            /* wait for the lock */
        } else if (p & CCM_ANALOG_PLL_USB1_BYPASS) {
            CCM_ANALOG_PLL_USB1_CLR = CCM_ANALOG_PLL_USB1_BYPASS;
        } else if (!(p & CCM_ANALOG_PLL_USB1_EN_USB_CLKS)) {
            CCM_ANALOG_PLL_USB1_SET = CCM_ANALOG_PLL_USB1_EN_USB_CLKS;
        } else {
            break;
        }
    }
    /* the PHY's 3.0 V regulator on (target 3.0 V, brown-out offset 6: the Teensy 4 core's
       setting) and the controller's clock gate */
    PMU_REG_3P0 = PMU_REG_3P0_OUTPUT_TRG(0x0F) | PMU_REG_3P0_BO_OFFSET(6) |
                  PMU_REG_3P0_ENABLE_LINREG;
    CCM_CCGR6 |= CCM_CCGR_ON << CCM_CCGR6_USBOH3_SHIFT;
    /* the PHY: soft reset (it may be running from before this image), then out of reset,
       clocks ungated, every power-down bit cleared */
    USBPHY1_CTRL_SET = USBPHY_CTRL_SFTRST;
    USBPHY1_CTRL_CLR = USBPHY_CTRL_SFTRST | USBPHY_CTRL_CLKGATE;
    USBPHY1_PWD = 0;
    controller_start();
}

void usb_cdc_task(void) {
    uint32_t sts = USB1_USBSTS & (USB_USBSTS_UI | USB_USBSTS_UEI | USB_USBSTS_PCI |
                                  USB_USBSTS_URI | USB_USBSTS_SLI);
    if (sts) USB1_USBSTS = sts; /* write 1 to clear */
    if (sts & USB_USBSTS_URI) bus_reset();
    /* suspended while the port says so; a suspend seen and already over still counts once,
       so that the port sees the link drop */
    usb_ctrl_suspend(&ctrl, (sts & USB_USBSTS_SLI) || (USB1_PORTSC1 & USB_PORTSC1_SUSP));
    if (sts & USB_USBSTS_PCI) usb_ctrl_set_speed(&ctrl, (USB1_PORTSC1 & USB_PORTSC1_HSP) != 0);
    ep0_service(); /* a finished OUT data stage before a new SETUP */
    if (USB1_ENDPTSETUPSTAT & 1u) ep0_setup();
    USB1_ENDPTCOMPLETE = USB1_ENDPTCOMPLETE; /* completions are read from the dTDs */
    rx_service();
    tx_service();
}

bool usb_cdc_connected(void) { return configured && usb_ctrl_connected(&ctrl); }

size_t usb_cdc_read(uint8_t *buf, size_t max) {
    size_t got = 0;
    rx_service();
    while (got < max && rx_full[rx_read]) {
        uint8_t b = rx_read;
        size_t k = (size_t)(rx_len[b] - rx_pos[b]);
        if (k > max - got) k = max - got;
        memcpy(buf + got, rx_buf[b] + rx_pos[b], k);
        got += k;
        rx_pos[b] = (uint16_t)(rx_pos[b] + k);
        if (rx_pos[b] == rx_len[b]) {
            rx_full[b] = false;
            rx_read ^= 1u;
            rx_service(); /* the buffer is free: prime it if the other one is not primed */
        }
    }
    return got;
}

size_t usb_cdc_write(const uint8_t *buf, size_t n) {
    if (!usb_cdc_connected()) return 0; /* nobody to send to: the caller keeps the bytes */
    tx_service();
    size_t room = TX_BUF - tx_len[tx_fill];
    size_t k = n < room ? n : room;
    memcpy(tx_buf[tx_fill] + tx_len[tx_fill], buf, k);
    tx_len[tx_fill] = (uint16_t)(tx_len[tx_fill] + k);
    tx_service(); /* send now if the endpoint is idle: a frame does not wait for the next */
    return k;
}
