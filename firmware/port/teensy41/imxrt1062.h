/* The i.MX RT1062 registers this port touches, and nothing else.
 *
 * Addresses and bit fields are those of the NXP "i.MX RT1060 Processor Reference Manual"
 * (IMXRT1060RM, Rev. 3): memory map, CCM (clock gating CCGR1/CCGR2/CCGR3, CSCMR1 PERCLK,
 * CBCMR LPSPI clock), IOMUXC (pad mux, pad control, LPSPI4 select-input daisy registers),
 * GPIO (chapter 12: DR, GDIR, DR_SET, DR_CLEAR), PIT and LPSPI; the Cortex-M7 core registers
 * (NVIC, SCB, DWT) are those of the ARMv7-M Architecture Reference Manual.  They were checked
 * against a public register header of the part (the Teensy 4 core library's imxrt.h) and are
 * written here in this project's own form.  Teensy 4.1 pin numbers -> pads are PJRC's
 * published pinout. */
#ifndef IMXRT1062_H
#define IMXRT1062_H

#include <stdint.h>

#define REG32(addr) (*(volatile uint32_t *)(addr))

/* ---- CCM, base 0x400FC000 */
#define CCM_CBCMR REG32(0x400FC018u)
#define CCM_CSCMR1 REG32(0x400FC01Cu)
#define CCM_CCGR1 REG32(0x400FC06Cu)
#define CCM_CCGR3 REG32(0x400FC074u)
#define CCM_CCGR0 REG32(0x400FC068u)
#define CCM_CCGR_ON 3u                                   /* 2-bit gate: on in run and wait */
#define CCM_CCGR0_GPIO2_SHIFT 30u
#define CCM_CCGR1_PIT_SHIFT 12u
#define CCM_CCGR1_LPSPI4_SHIFT 6u
#define CCM_CCGR3_GPIO4_SHIFT 12u
#define CCM_CSCMR1_PERCLK_CLK_SEL (1u << 6)              /* PERCLK from the 24 MHz oscillator */
#define CCM_CSCMR1_PERCLK_PODF_MASK 0x3Fu
#define CCM_CBCMR_LPSPI_CLK_SEL_MASK (3u << 4)
#define CCM_CBCMR_LPSPI_CLK_SEL(n) (((uint32_t)(n) & 3u) << 4)
#define CCM_CBCMR_LPSPI_PODF_MASK (7u << 26)
#define CCM_CBCMR_LPSPI_PODF(n) (((uint32_t)(n) & 7u) << 26)

/* ---- IOMUXC, base 0x401F8000: pad mux (ALT3 = LPSPI4 on GPIO_B0_0x, ALT5 = GPIO), pads */
#define IOMUXC_MUX_GPIO_EMC_04 REG32(0x401F8024u) /* Teensy pin 2: GPIO4_IO04 */
#define IOMUXC_MUX_GPIO_EMC_05 REG32(0x401F8028u) /* pin 3: GPIO4_IO05 */
#define IOMUXC_MUX_GPIO_EMC_06 REG32(0x401F802Cu) /* pin 4: GPIO4_IO06 */
#define IOMUXC_MUX_GPIO_EMC_08 REG32(0x401F8034u) /* pin 5: GPIO4_IO08 */
#define IOMUXC_MUX_GPIO_B0_00 REG32(0x401F813Cu)  /* pin 10: GPIO2_IO00 */
#define IOMUXC_MUX_GPIO_B0_01 REG32(0x401F8140u)  /* pin 12: LPSPI4_SDI */
#define IOMUXC_MUX_GPIO_B0_02 REG32(0x401F8144u)  /* pin 11: LPSPI4_SDO */
#define IOMUXC_MUX_GPIO_B0_03 REG32(0x401F8148u)  /* pin 13: LPSPI4_SCK */
#define IOMUXC_PAD_GPIO_B0_01 REG32(0x401F8330u)
#define IOMUXC_PAD_GPIO_B0_02 REG32(0x401F8334u)
#define IOMUXC_PAD_GPIO_B0_03 REG32(0x401F8338u)
#define IOMUXC_LPSPI4_SCK_SELECT_INPUT REG32(0x401F8520u)
#define IOMUXC_LPSPI4_SDI_SELECT_INPUT REG32(0x401F8524u)
#define IOMUXC_LPSPI4_SDO_SELECT_INPUT REG32(0x401F8528u)
#define IOMUXC_MUX_ALT3 3u
#define IOMUXC_MUX_ALT5 5u
#define IOMUXC_MUX_SION 0x10u
#define IOMUXC_PAD_DSE(n) (((uint32_t)(n) & 7u) << 3)
#define IOMUXC_PAD_SPEED(n) (((uint32_t)(n) & 3u) << 6)

/* ---- GPIO2 (0x401BC000), GPIO4 (0x401C4000) */
#define GPIO_DR(base) REG32((base) + 0x00u)
#define GPIO_GDIR(base) REG32((base) + 0x04u)
#define GPIO_DR_SET(base) REG32((base) + 0x84u)
#define GPIO_DR_CLEAR(base) REG32((base) + 0x88u)
#define GPIO2_BASE 0x401BC000u
#define GPIO4_BASE 0x401C4000u

/* ---- PIT, base 0x40084000: channel 0 */
#define PIT_MCR REG32(0x40084000u)
#define PIT_LDVAL0 REG32(0x40084100u)
#define PIT_TCTRL0 REG32(0x40084108u)
#define PIT_TFLG0 REG32(0x4008410Cu)
#define PIT_MCR_MDIS (1u << 1)
#define PIT_TCTRL_TIE (1u << 1)
#define PIT_TCTRL_TEN (1u << 0)
#define PIT_TFLG_TIF (1u << 0)
#define IRQ_PIT 122u

/* ---- LPSPI4, base 0x403A0000 */
#define LPSPI4_CR REG32(0x403A0010u)
#define LPSPI4_SR REG32(0x403A0014u)
#define LPSPI4_CFGR1 REG32(0x403A0024u)
#define LPSPI4_CCR REG32(0x403A0040u)
#define LPSPI4_FSR REG32(0x403A005Cu)
#define LPSPI4_TCR REG32(0x403A0060u)
#define LPSPI4_TDR REG32(0x403A0064u)
#define LPSPI4_RDR REG32(0x403A0074u)
#define LPSPI_CR_MEN (1u << 0)
#define LPSPI_CR_RST (1u << 1)
#define LPSPI_CR_RTF (1u << 8)
#define LPSPI_CR_RRF (1u << 9)
#define LPSPI_CFGR1_MASTER (1u << 0)
#define LPSPI_CCR_SCKDIV(n) (((uint32_t)(n) & 0xFFu) << 0)
#define LPSPI_CCR_DBT(n) (((uint32_t)(n) & 0xFFu) << 8)
#define LPSPI_CCR_PCSSCK(n) (((uint32_t)(n) & 0xFFu) << 16)
#define LPSPI_CCR_SCKPCS(n) (((uint32_t)(n) & 0xFFu) << 24)
#define LPSPI_TCR_FRAMESZ(n) (((uint32_t)(n) & 0xFFFu) << 0)
#define LPSPI_TCR_PRESCALE(n) (((uint32_t)(n) & 7u) << 27)
#define LPSPI_FSR_RXCOUNT(v) (((v) >> 16) & 0x1Fu)

/* ---- USB OTG1 and its PHY (IMXRT1060RM chapter "Universal Serial Bus Controller (USB)": the
 * device-mode registers at USB1 base 0x402E0000 + 0x140..0x1CC; chapter "USB PHY": USBPHY1 base
 * 0x400D9000; CCM_ANALOG PLL_USB1 (PLL3, 480 MHz) at 0x400D8010 with SET/CLR at +4/+8; PMU
 * REG_3P0 (the PHY's 3.0 V regulator) at 0x400D8120; the controller's clock gate CCGR6 CG0
 * "usboh3").  Checked against the Teensy 4 core library's imxrt.h and TinyUSB's ChipIdea
 * high-speed driver (src/portable/chipidea/ci_hs). */
#define CCM_CCGR6 REG32(0x400FC080u)
#define CCM_CCGR6_USBOH3_SHIFT 0u
#define CCM_ANALOG_PLL_USB1 REG32(0x400D8010u)
#define CCM_ANALOG_PLL_USB1_SET REG32(0x400D8014u)
#define CCM_ANALOG_PLL_USB1_CLR REG32(0x400D8018u)
#define CCM_ANALOG_PLL_USB1_DIV_SELECT (1u << 1)   /* 0: 480 MHz (the only mode USB takes) */
#define CCM_ANALOG_PLL_USB1_EN_USB_CLKS (1u << 6)  /* PLL3's clocks to the USB PHY */
#define CCM_ANALOG_PLL_USB1_POWER (1u << 12)
#define CCM_ANALOG_PLL_USB1_ENABLE (1u << 13)
#define CCM_ANALOG_PLL_USB1_BYPASS (1u << 16)
#define CCM_ANALOG_PLL_USB1_LOCK (1u << 31)
#define PMU_REG_3P0 REG32(0x400D8120u)
#define PMU_REG_3P0_ENABLE_LINREG (1u << 0)
#define PMU_REG_3P0_BO_OFFSET(n) (((uint32_t)(n) & 7u) << 4)
#define PMU_REG_3P0_OUTPUT_TRG(n) (((uint32_t)(n) & 0x1Fu) << 8) /* 0x0F: 3.0 V */

#define USBPHY1_PWD REG32(0x400D9000u)      /* all power-down bits: 0 = powered */
#define USBPHY1_CTRL REG32(0x400D9030u)
#define USBPHY1_CTRL_SET REG32(0x400D9034u)
#define USBPHY1_CTRL_CLR REG32(0x400D9038u)
#define USBPHY_CTRL_CLKGATE (1u << 30)
#define USBPHY_CTRL_SFTRST (1u << 31)

#define USB1_USBCMD REG32(0x402E0140u)
#define USB1_USBSTS REG32(0x402E0144u)
#define USB1_USBINTR REG32(0x402E0148u)
#define USB1_DEVICEADDR REG32(0x402E0154u)
#define USB1_ENDPTLISTADDR REG32(0x402E0158u) /* the dQH list, 2 KB aligned */
#define USB1_PORTSC1 REG32(0x402E0184u)
#define USB1_USBMODE REG32(0x402E01A8u)
#define USB1_ENDPTSETUPSTAT REG32(0x402E01ACu)
#define USB1_ENDPTPRIME REG32(0x402E01B0u)
#define USB1_ENDPTFLUSH REG32(0x402E01B4u)
#define USB1_ENDPTSTAT REG32(0x402E01B8u)
#define USB1_ENDPTCOMPLETE REG32(0x402E01BCu)
#define USB1_ENDPTCTRL(n) REG32(0x402E01C0u + 4u * (n)) /* n = 0..7 */
#define USB_USBCMD_RS (1u << 0)
#define USB_USBCMD_RST (1u << 1)
#define USB_USBCMD_SUTW (1u << 13)           /* setup tripwire */
#define USB_USBCMD_ITC_MASK (0xFFu << 16)
#define USB_USBSTS_UI (1u << 0)
#define USB_USBSTS_UEI (1u << 1)
#define USB_USBSTS_PCI (1u << 2)             /* port change: end of a reset, resume */
#define USB_USBSTS_URI (1u << 6)             /* USB reset received */
#define USB_USBSTS_SLI (1u << 8)             /* entered suspend */
#define USB_DEVICEADDR_USBADRA (1u << 24)    /* apply USBADR after the next IN status stage */
#define USB_DEVICEADDR_USBADR(n) (((uint32_t)(n) & 0x7Fu) << 25)
#define USB_PORTSC1_SUSP (1u << 7)
#define USB_PORTSC1_PR (1u << 8)             /* port reset (the bus reset still driven) */
#define USB_PORTSC1_HSP (1u << 9)            /* high-speed port */
#define USB_PORTSC1_PFSC (1u << 24)          /* force full speed: left 0 */
#define USB_USBMODE_CM_DEVICE 2u
#define USB_USBMODE_CM_MASK 3u
#define USB_USBMODE_SLOM (1u << 3)           /* setup lockout off: the tripwire is used instead */
#define USB_ENDPTCTRL_RXS (1u << 0)          /* stall */
#define USB_ENDPTCTRL_RXT(t) (((uint32_t)(t) & 3u) << 2) /* 0 control, 2 bulk, 3 interrupt */
#define USB_ENDPTCTRL_RXR (1u << 6)          /* data toggle reset */
#define USB_ENDPTCTRL_RXE (1u << 7)
#define USB_ENDPTCTRL_TXS (1u << 16)
#define USB_ENDPTCTRL_TXT(t) (((uint32_t)(t) & 3u) << 18)
#define USB_ENDPTCTRL_TXR (1u << 22)
#define USB_ENDPTCTRL_TXE (1u << 23)
#define USB_EP_BIT(ep, in) (1u << ((ep) + ((in) ? 16u : 0u))) /* ENDPTPRIME/FLUSH/STAT/COMPLETE */

/* ---- Cortex-M7 core (ARMv7-M) */
#define NVIC_ISER(n) REG32(0xE000E100u + 4u * (n))
#define NVIC_IPR8(irq) (*(volatile uint8_t *)(0xE000E400u + (irq)))
#define SCB_VTOR REG32(0xE000ED08u)
#define SCB_CPACR REG32(0xE000ED88u)
#define DEMCR REG32(0xE000EDFCu)
#define DEMCR_TRCENA (1u << 24)
#define DWT_CTRL REG32(0xE0001000u)
#define DWT_CTRL_CYCCNTENA (1u << 0)
#define DWT_CYCCNT REG32(0xE0001004u)

#endif
