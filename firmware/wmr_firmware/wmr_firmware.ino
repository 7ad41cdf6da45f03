/*
 * wmr_firmware: differential-drive base for wmr_backstepping.
 *
 * - quadrature decoding (x4) of both wheel encoders in a pin-change interrupt;
 * - a PID speed loop per wheel at 100 Hz on the measured interval, error in counts/s,
 *   output PWM;
 * - encoder reports stamped with the MCU clock, at the configured period;
 * - a host-silence watchdog: no valid frame for watchdog_ms -> motors off;
 * - the hardware watchdog: a loop that hangs for WDT_TIMEOUT resets the MCU (motors off);
 * - the wmr protocol (docs/serial_protocol.md) through wmr_protocol.c.
 */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "board_config.h"
#include "wmr_protocol.h"

static const uint8_t FW_MAJOR = 1;
static const uint8_t FW_MINOR = 0;
static const uint32_t PID_PERIOD_US = 10000UL;
static const float PID_DT = PID_PERIOD_US * 1e-6f;
static const float MAX_PWM = 255.0f;
static uint16_t * const BOOT_ID_ADDRESS = (uint16_t *)0;

/* x4 decoding: index (previous AB << 2) | current AB; impossible jumps count 0. */
static const int8_t QUADRATURE_STEP[16] = {0, 1, -1, 0, -1, 0, 0, 1, 1, 0, 0, -1, 0, -1, 1, 0};

/* Unsigned: they wrap modulo 2^32 with defined behaviour; the host unwraps them. */
static volatile uint32_t encoder_counts[2];
static volatile uint8_t encoder_state[2];

struct WheelPid {
  float integral;
  float last_measured;
  uint32_t last_counts;
  float pwm;
};

static wmr_parser_t parser;
static wmr_set_pid_t gains = {0.0134f, 0.167f, 0.0f, 0.0267f};
static WheelPid wheels[2];
static int32_t targets[2];
static uint8_t tx_seq;
static uint16_t boot_id;
static uint16_t sample_period_ms = 20;
static uint16_t watchdog_ms = 500;
static uint32_t last_rx_ms;
static uint32_t next_pid_us;
static uint32_t next_sample_us;
static bool greeted;
static bool watchdog_tripped;
static bool saturated;
static uint8_t rx_errors;
static uint16_t parser_errors_seen;

static inline uint8_t channel_bits(uint8_t pins, uint8_t a_bit, uint8_t b_bit)
{
  return (uint8_t)((((pins >> a_bit) & 1) << 1) | ((pins >> b_bit) & 1));
}

ISR(ENC_PCINT_VECT)
{
  uint8_t pins = ENC_PIN_REG;
  uint8_t left = channel_bits(pins, ENC_LEFT_A_BIT, ENC_LEFT_B_BIT);
  uint8_t right = channel_bits(pins, ENC_RIGHT_A_BIT, ENC_RIGHT_B_BIT);
  int8_t left_step = (int8_t)(ENC_LEFT_SIGN * QUADRATURE_STEP[(encoder_state[0] << 2) | left]);
  int8_t right_step = (int8_t)(ENC_RIGHT_SIGN * QUADRATURE_STEP[(encoder_state[1] << 2) | right]);
  encoder_counts[0] += (uint32_t)(int32_t)left_step;
  encoder_counts[1] += (uint32_t)(int32_t)right_step;
  encoder_state[0] = left;
  encoder_state[1] = right;
}

static void read_counts(uint32_t *left, uint32_t *right, uint32_t *time_us, bool zero)
{
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
    *time_us = micros();
    *left = encoder_counts[0];
    *right = encoder_counts[1];
    if (zero) {
      encoder_counts[0] = 0;
      encoder_counts[1] = 0;
    }
  }
}

static void send(wmr_msg_t *msg)
{
  uint8_t wire[WMR_MAX_WIRE];
  uint16_t len;
  msg->seq = tx_seq++;
  len = wmr_encode(msg, wire, sizeof wire);
  /* Never block the control loop: drop the frame (the host sees a seq gap). */
  if (len && WMR_SERIAL.availableForWrite() >= (int)len) {
    WMR_SERIAL.write(wire, len);
  }
}

static void set_motor(uint8_t pwm_pin, uint8_t dir_pin, int8_t sign, float pwm)
{
  float value = sign * pwm;
  digitalWrite(dir_pin, value < 0.0f ? HIGH : LOW);
  analogWrite(pwm_pin, (int)(value < 0.0f ? -value : value));
}

static void apply_pwm()
{
  set_motor(MOTOR_LEFT_PWM_PIN, MOTOR_LEFT_DIR_PIN, MOTOR_LEFT_SIGN, wheels[0].pwm);
  set_motor(MOTOR_RIGHT_PWM_PIN, MOTOR_RIGHT_DIR_PIN, MOTOR_RIGHT_SIGN, wheels[1].pwm);
}

static void stop_motors()
{
  targets[0] = targets[1] = 0;
  for (uint8_t i = 0; i < 2; ++i) {
    wheels[i].integral = 0.0f;
    wheels[i].pwm = 0.0f;
  }
  apply_pwm();
}

static uint8_t status_flags()
{
  uint8_t flags = 0;
  if (!greeted) flags |= WMR_STATUS_BOOT;
  if (watchdog_tripped) flags |= WMR_STATUS_WATCHDOG;
  if (saturated) flags |= WMR_STATUS_SATURATED;
  return flags;
}

static void send_report(bool zero_after)
{
  wmr_msg_t msg;
  msg.type = WMR_MSG_ENCODER;
  uint32_t left, right;
  read_counts(&left, &right, &msg.u.encoder.time_us, zero_after);
  /* The wire carries the two's complement of the wrapping counters. */
  msg.u.encoder.left = (int32_t)left;
  msg.u.encoder.right = (int32_t)right;
  msg.u.encoder.status = status_flags() | (zero_after ? WMR_STATUS_COUNTERS_ZEROED : 0);
  msg.u.encoder.rx_errors = rx_errors;
  if (zero_after) {
    wheels[0].last_counts = wheels[1].last_counts = 0;
  }
  send(&msg);
}

static void send_ack(const wmr_msg_t *command, uint8_t result)
{
  wmr_msg_t msg;
  msg.type = WMR_MSG_ACK;
  msg.u.ack.cmd_type = command->type;
  msg.u.ack.cmd_seq = command->seq;
  msg.u.ack.result = result;
  send(&msg);
}

static bool valid_gain(float g)
{
  return g >= 0.0f && g < 1e6f;  /* also false for NaN */
}

static void handle(const wmr_msg_t *msg)
{
  if (msg->type & 0x80) {
    ++rx_errors;  /* an MCU -> host frame: echo or crossed wires */
    return;
  }
  last_rx_ms = millis();
  switch (msg->type) {
    case WMR_MSG_HELLO: {
      wmr_msg_t reply;
      if (msg->u.hello.host_version == WMR_PROTOCOL_VERSION) {
        greeted = true;
      }
      reply.type = WMR_MSG_HELLO_REPLY;
      reply.u.hello_reply.protocol_version = WMR_PROTOCOL_VERSION;
      reply.u.hello_reply.fw_major = FW_MAJOR;
      reply.u.hello_reply.fw_minor = FW_MINOR;
      reply.u.hello_reply.board = WMR_BOARD_CODE;
      reply.u.hello_reply.boot_id = boot_id;
      reply.u.hello_reply.sample_period_ms = sample_period_ms;
      reply.u.hello_reply.watchdog_ms = watchdog_ms;
      reply.u.hello_reply.time_us = micros();
      send(&reply);
      break;
    }
    case WMR_MSG_SET_SPEED:
      targets[0] = msg->u.set_speed.left;
      targets[1] = msg->u.set_speed.right;
      watchdog_tripped = false;
      break;
    case WMR_MSG_STOP:
      stop_motors();
      send_ack(msg, WMR_ACK_OK);
      break;
    case WMR_MSG_RESET_COUNTERS:
      send_report(true);
      send_ack(msg, WMR_ACK_OK);
      break;
    case WMR_MSG_SET_PID:
      if (valid_gain(msg->u.set_pid.kp) && valid_gain(msg->u.set_pid.ki) &&
          valid_gain(msg->u.set_pid.kd) && valid_gain(msg->u.set_pid.kf)) {
        gains = msg->u.set_pid;
        send_ack(msg, WMR_ACK_OK);
      } else {
        send_ack(msg, WMR_ACK_BAD_ARG);
      }
      break;
    case WMR_MSG_SET_CONFIG:
      if (msg->u.set_config.sample_period_ms >= 5 && msg->u.set_config.sample_period_ms <= 1000 &&
          msg->u.set_config.watchdog_ms >= 50 && msg->u.set_config.watchdog_ms <= 10000) {
        sample_period_ms = msg->u.set_config.sample_period_ms;
        watchdog_ms = msg->u.set_config.watchdog_ms;
        next_sample_us = micros() + 1000UL * sample_period_ms;
        send_ack(msg, WMR_ACK_OK);
      } else {
        send_ack(msg, WMR_ACK_BAD_ARG);
      }
      break;
    default:
      send_ack(msg, WMR_ACK_UNSUPPORTED);
      break;
  }
}

static uint32_t last_pid_us;  /* when pid_step last read the counters */

static void pid_step()
{
  uint32_t counts[2];
  uint32_t read_us;
  bool any_saturated = false;
  if (!watchdog_tripped && millis() - last_rx_ms > watchdog_ms) {
    watchdog_tripped = true;
    stop_motors();
  }
  read_counts(&counts[0], &counts[1], &read_us, false);
  /* The interval the counts were gathered over: after a late tick it is longer than
   * PID_PERIOD_US (the schedule then skips a tick), and dividing by the nominal period
   * would read a speed too high and settle slow. */
  float dt = (float)(uint32_t)(read_us - last_pid_us) * 1e-6f;
  last_pid_us = read_us;
  if (dt <= 0.0f) {
    dt = PID_DT;
  }
  for (uint8_t i = 0; i < 2; ++i) {
    WheelPid &wheel = wheels[i];
    float target = (float)targets[i];
    float measured = (float)(int32_t)(counts[i] - wheel.last_counts) / dt;
    wheel.last_counts = counts[i];
    if (targets[i] == 0) {
      /* Zero target: motor off rather than a PID fighting encoder noise. */
      wheel.integral = 0.0f;
      wheel.pwm = 0.0f;
      wheel.last_measured = measured;
      continue;
    }
    float error = target - measured;
    float derivative = (measured - wheel.last_measured) / dt;
    wheel.last_measured = measured;
    float unclamped = gains.kf * target + gains.kp * error + wheel.integral - gains.kd * derivative;
    float output = unclamped > MAX_PWM ? MAX_PWM : (unclamped < -MAX_PWM ? -MAX_PWM : unclamped);
    if (output == unclamped || (output > 0.0f) != (error > 0.0f)) {
      /* Conditional integration: no wind-up while saturated. */
      float integral = wheel.integral + gains.ki * error * dt;
      wheel.integral = integral > MAX_PWM ? MAX_PWM : (integral < -MAX_PWM ? -MAX_PWM : integral);
    } else {
      any_saturated = true;
    }
    wheel.pwm = output;
  }
  saturated = any_saturated;
  apply_pwm();
}

#ifdef WMR_TEST_WRAP
/* Test builds only: start the counters and the clock a few seconds before they wrap. */
extern volatile unsigned long timer0_overflow_count;
extern volatile unsigned long timer0_millis;
#endif

void setup()
{
  /* After a watchdog reset the watchdog stays on at its shortest period: off first. */
  MCUSR = 0;
  wdt_disable();
#ifdef WMR_TEST_WRAP
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
    timer0_overflow_count = 4191374UL;  /* micros() = 2^32 - 3 s */
    timer0_millis = 4291967UL;
    encoder_counts[0] = encoder_counts[1] = 0x7FFFFFFFUL - 3000UL;
  }
#endif
  boot_id = (uint16_t)(eeprom_read_word(BOOT_ID_ADDRESS) + 1);
  if (boot_id == 0) {
    boot_id = 1;
  }
  eeprom_update_word(BOOT_ID_ADDRESS, boot_id);

  pinMode(MOTOR_LEFT_PWM_PIN, OUTPUT);
  pinMode(MOTOR_LEFT_DIR_PIN, OUTPUT);
  pinMode(MOTOR_RIGHT_PWM_PIN, OUTPUT);
  pinMode(MOTOR_RIGHT_DIR_PIN, OUTPUT);
  stop_motors();

  const uint8_t mask = (uint8_t)((1 << ENC_LEFT_A_BIT) | (1 << ENC_LEFT_B_BIT) |
                                 (1 << ENC_RIGHT_A_BIT) | (1 << ENC_RIGHT_B_BIT));
  ENC_DDR_REG &= (uint8_t)~mask;
  ENC_PORT_REG |= mask;  /* pull-ups for open-collector encoders */
  encoder_state[0] = channel_bits(ENC_PIN_REG, ENC_LEFT_A_BIT, ENC_LEFT_B_BIT);
  encoder_state[1] = channel_bits(ENC_PIN_REG, ENC_RIGHT_A_BIT, ENC_RIGHT_B_BIT);
  ENC_PCMSK_REG |= mask;
  PCICR |= (uint8_t)(1 << ENC_PCIE_BIT);

  wmr_parser_init(&parser);
  WMR_SERIAL.begin(WMR_BAUD);
  last_rx_ms = millis();
  next_pid_us = micros() + PID_PERIOD_US;
  last_pid_us = micros();
  next_sample_us = micros() + 1000UL * sample_period_ms;
  /* The loop runs every few tens of microseconds; one that stops for 250 ms is hung. */
  wdt_enable(WDTO_250MS);
}

void loop()
{
  wmr_msg_t msg;
  wdt_reset();
#ifdef WMR_TEST_HANG
  /* Test builds only: hang with the motors driving, 3 s after the start. */
  if (millis() > 3000UL && (targets[0] != 0 || targets[1] != 0)) {
    for (;;) {
    }
  }
#endif
  while (WMR_SERIAL.available() > 0) {
    if (wmr_parser_feed(&parser, (uint8_t)WMR_SERIAL.read(), &msg)) {
      handle(&msg);
    }
  }
  uint16_t errors = (uint16_t)(parser.crc_errors + parser.format_errors + parser.overflows);
  rx_errors = (uint8_t)(rx_errors + (uint8_t)(errors - parser_errors_seen));
  parser_errors_seen = errors;

#ifdef WMR_TEST_LATE_TICK
  /* Test builds only: after every 8th tick the loop is busy for 25 ms (a long interrupt,
   * a slow exchange): the next tick comes 15 ms late, one tick of the schedule skipped. */
  static uint8_t ticks = 0;
  if (ticks >= 8) {
    ticks = 0;
    delayMicroseconds(12500);
    delayMicroseconds(12500);
  }
#endif
  uint32_t now = micros();
  if ((int32_t)(now - next_pid_us) >= 0) {
    next_pid_us += PID_PERIOD_US;
    if ((int32_t)(now - next_pid_us) >= 0) {
      next_pid_us = now + PID_PERIOD_US;  /* fell behind: skip, do not burst */
    }
#ifdef WMR_TEST_LATE_TICK
    ++ticks;
#endif
    pid_step();
  }
  if ((int32_t)(now - next_sample_us) >= 0) {
    next_sample_us += 1000UL * sample_period_ms;
    if ((int32_t)(now - next_sample_us) >= 0) {
      next_sample_us = now + 1000UL * sample_period_ms;
    }
    send_report(false);
  }
}
