/*
 * Pin map and serial port per board.  Change the pins here to match the
 * robot's wiring; the encoders must stay on one pin-change-interrupt port.
 *
 * Motor driver: one PWM pin and one direction pin per motor (DRV8838, MD10C,
 * Arduino Motor Shield style).  Encoders: A and B channels of both wheels,
 * decoded x4 (quadrature_factor 4 on the host).
 */
#ifndef WMR_BOARD_CONFIG_H
#define WMR_BOARD_CONFIG_H

#include <avr/io.h>

#if defined(__AVR_ATmega32U4__)
/* Leonardo, Yun: encoders on D8, D9, D10, D11 = PB4..PB7 (PCINT4..7). */
#define ENC_PCINT_VECT PCINT0_vect
#define ENC_PIN_REG PINB
#define ENC_DDR_REG DDRB
#define ENC_PORT_REG PORTB
#define ENC_PCMSK_REG PCMSK0
#define ENC_PCIE_BIT PCIE0
#define ENC_LEFT_A_BIT 4
#define ENC_LEFT_B_BIT 5
#define ENC_RIGHT_A_BIT 6
#define ENC_RIGHT_B_BIT 7
#if defined(ARDUINO_AVR_YUN)
/* The Yun's Linux side is on Serial1; expose it over Wi-Fi with ser2net/socat. */
#define WMR_SERIAL Serial1
#define WMR_BOARD_CODE WMR_BOARD_YUN
#else
#define WMR_SERIAL Serial
#define WMR_BOARD_CODE WMR_BOARD_LEONARDO
#endif

#elif defined(__AVR_ATmega328P__)
/* Uno: encoders on A0, A1, A2, A3 = PC0..PC3 (PCINT8..11). */
#define ENC_PCINT_VECT PCINT1_vect
#define ENC_PIN_REG PINC
#define ENC_DDR_REG DDRC
#define ENC_PORT_REG PORTC
#define ENC_PCMSK_REG PCMSK1
#define ENC_PCIE_BIT PCIE1
#define ENC_LEFT_A_BIT 0
#define ENC_LEFT_B_BIT 1
#define ENC_RIGHT_A_BIT 2
#define ENC_RIGHT_B_BIT 3
#define WMR_SERIAL Serial
#define WMR_BOARD_CODE WMR_BOARD_UNO

#else
#error "wmr_firmware supports ATmega32u4 (Leonardo, Yun) and ATmega328P (Uno)"
#endif

/* Motors: PWM on D5 and D6, direction on D4 and D7.  Uno (328P): D5 = OC0B and
 * D6 = OC0A, both Timer0 (976 Hz).  Leonardo/Yun (32u4): D5 = OC3A (Timer3) and
 * D6 = OC4D (Timer4, which simavr does not model: see README). */
#define MOTOR_LEFT_PWM_PIN 5
#define MOTOR_LEFT_DIR_PIN 4
#define MOTOR_RIGHT_PWM_PIN 6
#define MOTOR_RIGHT_DIR_PIN 7

/* Mirror-mounted wheels: flip so that forward motion counts up on both. */
#define ENC_LEFT_SIGN 1
#define ENC_RIGHT_SIGN (-1)
#define MOTOR_LEFT_SIGN 1
#define MOTOR_RIGHT_SIGN (-1)

#define WMR_BAUD 115200UL

#endif /* WMR_BOARD_CONFIG_H */
