/* The USB CDC-ACM device stack the port needs: usb_cdc.c (the controller, polled) and
 * usb_ctrl.c (descriptors and control requests, host-tested by tests/test_usb.c), written
 * against the reference manual's USB chapter; docs/firmware.md says what has been checked.
 * Any other high-speed stack for the i.MX RT1062's USB OTG1 controller could sit behind these
 * five functions.  Contract:
 *  - called from the main loop only, never from the sample ISR; none blocks;
 *  - usb_cdc_read copies at most max received bytes, returns how many (0: none);
 *  - usb_cdc_write queues at most n bytes for the IN endpoint, returns how many it took
 *    (fewer when its buffers are full; it must never block or drop silently), and sends a
 *    short packet when nothing more is queued, so a frame does not wait for the next one;
 *  - usb_cdc_connected is true while the device is configured and the host holds DTR
 *    (a USB reset, suspend or DTR drop makes it false: the port then calls daq_link_down);
 *  - high speed (480 Mbit/s), bulk endpoints of 512 bytes; the line coding is ignored. */
#ifndef USB_CDC_H
#define USB_CDC_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

void usb_cdc_init(void);
void usb_cdc_task(void); /* called from the main loop: endpoint and control housekeeping */
size_t usb_cdc_read(uint8_t *buf, size_t max);
size_t usb_cdc_write(const uint8_t *buf, size_t n);
bool usb_cdc_connected(void);

#endif
