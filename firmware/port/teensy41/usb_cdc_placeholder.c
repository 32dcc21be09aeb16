/* Link placeholder for the USB CDC stack that is not built here (usb_cdc.h): it lets the
 * image link so that its size can be checked.  An image built with it never connects: the
 * firmware stays disarmed, with the DAC at the 0 V code.  Replace it with a real stack. */
#include "usb_cdc.h"

void usb_cdc_init(void) {}
void usb_cdc_task(void) {}
size_t usb_cdc_read(uint8_t *buf, size_t max) {
    (void)buf;
    (void)max;
    return 0;
}
size_t usb_cdc_write(const uint8_t *buf, size_t n) {
    (void)buf;
    (void)n;
    return 0;
}
bool usb_cdc_connected(void) { return false; }
