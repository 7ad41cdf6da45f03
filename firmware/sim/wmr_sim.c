/*
 * wmr_sim: the Uno build of wmr_firmware executed in simavr, in the loop with a
 * simulated differential-drive base.
 *
 * - UART0 <-> a pseudo-terminal of our own (raw, non-blocking master, polled
 *   in the simulation thread; no uart_pty thread, no fixed symlink); its slave
 *   path is the first line on stdout: "PTY /dev/pts/N";
 * - the motor pins of board_config.h (Uno: PWM D5 = PD5 and D6 = PD6 on Timer0,
 *   direction D4 = PD4 and D7 = PD7) are watched; the duty of each wheel is the
 *   share of time its PWM pin was high, measured from the pin edges;
 * - one first-order motor per wheel: tau * w' = w_max * (u - load / T_stall) - w
 *   (u the signed duty, the direction pin HIGH meaning reverse), integrated
 *   every 25 us; a settable load torque per wheel;
 * - x4 quadrature edges on the encoder pins (A0..A3 = PC0..PC3, pin-change
 *   interrupt PCINT1), at most one edge per wheel per step (40 k counts/s);
 * - paced to real time (or to --time-scale K times real time, K >= 1, so that MCU time per
 *   host second is the same on every host), or --free-running: behind its pace (the host
 *   busy) it runs flat out until it has caught up, as a real MCU's clock never waits for
 *   the host; only a lag over CATCH_UP_LIMIT (the harness stopped, a debugger) is given
 *   up, and counted;
 * - a line-based control channel on stdin/stdout (see usage()).
 *
 * A simavr reset (the "reset" command or the AVR watchdog) drops the cycle
 * timers and zeroes the I/O registers: the step timer is re-armed and the
 * encoder pins re-driven after it.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <pty.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/select.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_io.h"
#include "avr_ioport.h"
#include "avr_uart.h"

#define FREQUENCY 16000000UL
#define STEP_CYCLES 400UL     /* 25 us model step */
#define POLL_CYCLES 16000UL   /* 1 ms: host I/O, control channel, pacing */
#define DUTY_WINDOW 41         /* steps: one Timer0 PWM period (1.024 ms) */
#define PINC_ADDR 0x26        /* ATmega328P PINC in data space */
#define CATCH_UP_LIMIT 2.0    /* [s] behind real time beyond which the lag is given up */
#define PI 3.14159265358979323846

/* One wheel: pins (board_config.h, Uno), model and encoder state. */
struct wheel {
  char pwm_port; int pwm_bit;
  char dir_port; int dir_bit;
  int enc_a_bit, enc_b_bit;     /* on port C */
  int sign;                     /* +1: motor forward is robot forward */
  avr_irq_t *pwm_irq, *dir_irq, *a_irq, *b_irq;
  int pwm_level;
  avr_cycle_count_t high_since, high_cycles;  /* high time in the current step */
  double duty;                  /* signed, over the last DUTY_WINDOW steps */
  double duty_sum;
  int duty_steps;
  double speed, angle;          /* motor shaft [rad/s], [rad] */
  double load, pending_load;    /* torque opposing robot-forward motion [N m] */
  long counts;                  /* counts emitted on the pins (motor sense) */
};

static struct wheel wheels[2] = {
  {.pwm_port = 'D', .pwm_bit = 5, .dir_port = 'D', .dir_bit = 4, .enc_a_bit = 0, .enc_b_bit = 1,
   .sign = 1},
  {.pwm_port = 'D', .pwm_bit = 6, .dir_port = 'D', .dir_bit = 7, .enc_a_bit = 2, .enc_b_bit = 3,
   .sign = -1},
};
static const uint8_t GRAY[4] = {0, 1, 3, 2};  /* AB for counts & 3: B leads A */

static avr_t *avr;
static double w_max = 25.0, tau = 0.08, stall_torque = 0.5, counts_per_turn = 2400.0;
static double wheel_radius = 0.035, track = 0.20;
static double pose_x, pose_y, pose_th;
static double load_at = -1.0;   /* sim time at which pending loads apply, < 0: none */
static int free_running;
static double time_scale = 1.0; /* MCU seconds per host second when paced */
static int master_fd = -1, slave_fd = -1;
static uint8_t rx_buf[4096], tx_buf[4096];
static size_t rx_len, tx_len;
static int uart_xoff;
static int reset_seen;
static unsigned long resets, uart_dropped;
static avr_cycle_count_t last_step;
static FILE *ctl;               /* the control channel: the original stdout */
static double wall0, sim0;      /* pacing anchors: wall and sim time that correspond */
static double lag_max;          /* largest lag behind real time seen [s] */
static double lag_lost;         /* lag given up (over CATCH_UP_LIMIT) [s] */
static double rx_at = -1.0;     /* MCU time at which the host's last bytes came in [s] */

static double sim_time(void) { return (double)avr->cycle / FREQUENCY; }

static double wall_time(void)
{
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void on_pwm(struct avr_irq_t *irq, uint32_t value, void *param)
{
  struct wheel *w = param;
  int level = value & 1;
  (void)irq;
  if (level == w->pwm_level) return;
  if (level) {
    w->high_since = avr->cycle;
  } else {
    w->high_cycles += avr->cycle - w->high_since;
  }
  w->pwm_level = level;
}

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
  (void)irq; (void)param;
  if (tx_len < sizeof tx_buf) {
    tx_buf[tx_len++] = (uint8_t)value;
  } else {
    ++uart_dropped;
  }
}

static void on_xoff(struct avr_irq_t *irq, uint32_t value, void *param)
{
  (void)irq; (void)param;
  uart_xoff = value != 0;
}

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
  (void)irq; (void)param;
  if (value) uart_xoff = 0;
}

static void drive_encoder(struct wheel *w)
{
  uint8_t ab = GRAY[w->counts & 3];
  avr_raise_irq(w->a_irq, (ab >> 1) & 1);
  avr_raise_irq(w->b_irq, ab & 1);
}

/* The model step: duty from the pin edges, motor, encoder edges, pose. */
static avr_cycle_count_t step(struct avr_t *a, avr_cycle_count_t when, void *param)
{
  double dt = (double)(when - last_step) / FREQUENCY;
  double forward[2];
  (void)a; (void)param;
  if (dt <= 0.0) return when + STEP_CYCLES;
  if (load_at >= 0.0 && sim_time() >= load_at) {
    wheels[0].load = wheels[0].pending_load;
    wheels[1].load = wheels[1].pending_load;
    load_at = -1.0;
  }
  for (int i = 0; i < 2; ++i) {
    struct wheel *w = &wheels[i];
    avr_cycle_count_t high = w->high_cycles;
    if (w->pwm_level) high += when - w->high_since;
    w->high_since = when;
    w->high_cycles = 0;
    double duty = (double)high / (double)(when - last_step);
    if (duty > 1.0) duty = 1.0;
    if (w->dir_irq->value & 1) duty = -duty;
    w->duty_sum += duty;
    if (++w->duty_steps == DUTY_WINDOW) {
      w->duty = w->duty_sum / DUTY_WINDOW;
      w->duty_sum = 0.0;
      w->duty_steps = 0;
    }
    /* The load opposes robot-forward motion; in motor sense it carries the sign. */
    double steady = w_max * (duty - w->sign * w->load / stall_torque);
    double decay = exp(-dt / tau);
    w->angle += steady * dt + (w->speed - steady) * tau * (1.0 - decay);
    w->speed = steady + (w->speed - steady) * decay;
    long target = (long)floor(w->angle * counts_per_turn / (2.0 * PI));
    if (target != w->counts) {
      w->counts += target > w->counts ? 1 : -1;
      drive_encoder(w);
    }
    forward[i] = w->sign * w->speed * wheel_radius;
  }
  double v = 0.5 * (forward[0] + forward[1]), omega = (forward[1] - forward[0]) / track;
  pose_x += v * cos(pose_th + 0.5 * omega * dt) * dt;
  pose_y += v * sin(pose_th + 0.5 * omega * dt) * dt;
  pose_th += omega * dt;
  last_step = when;
  return when + STEP_CYCLES;
}

/* How far the simulation is behind real time [s] (negative: ahead, waiting). */
/* How far the MCU is behind its pace [host s]. */
static double lag(void) { return (wall_time() - wall0) - (sim_time() - sim0) / time_scale; }

static void (*core_reset)(struct avr_t *a);

static void on_reset(struct avr_t *a)
{
  if (core_reset) core_reset(a);
  reset_seen = 1;  /* re-arm and re-drive once the I/O modules are reset too */
}

/* After any reset: step timer again, encoder PIN bits as the wheels are, PWM off. */
static void after_reset(void)
{
  reset_seen = 0;
  ++resets;
  for (int i = 0; i < 2; ++i) {
    struct wheel *w = &wheels[i];
    uint8_t ab = GRAY[w->counts & 3];
    avr->data[PINC_ADDR] = (uint8_t)((avr->data[PINC_ADDR] & ~((1 << w->enc_a_bit) |
                                                               (1 << w->enc_b_bit))) |
                                     (((ab >> 1) & 1) << w->enc_a_bit) |
                                     ((ab & 1) << w->enc_b_bit));
    w->pwm_level = 0;
    w->high_cycles = 0;
    /* The pins come up low: a window begun before the reset says nothing about now. */
    w->duty = 0.0;
    w->duty_sum = 0.0;
    w->duty_steps = 0;
    avr_raise_irq(w->pwm_irq, 0);
  }
  uart_xoff = 0;
  last_step = avr->cycle;
  avr_cycle_timer_register(avr, STEP_CYCLES, step, NULL);
}

static void no_sleep(struct avr_t *a, avr_cycle_count_t how_long)
{
  (void)a; (void)how_long;  /* pacing is ours */
}

static void command(char *line)
{
  char word[32] = "";
  double l, r, at;
  int n = sscanf(line, "%31s", word);
  if (n < 1) return;
  if (!strcmp(word, "truth")) {
    fprintf(ctl, "TRUTH t=%.6f left=%.6f right=%.6f left_speed=%.5f right_speed=%.5f "
            "left_duty=%.4f right_duty=%.4f x=%.5f y=%.5f theta=%.5f left_counts=%ld "
            "right_counts=%ld resets=%lu lag=%.4f lag_max=%.4f lag_lost=%.4f rx_at=%.6f\n",
            sim_time(),
            wheels[0].sign * wheels[0].angle, wheels[1].sign * wheels[1].angle,
            wheels[0].sign * wheels[0].speed, wheels[1].sign * wheels[1].speed,
            wheels[0].sign * wheels[0].duty, wheels[1].sign * wheels[1].duty,
            pose_x, pose_y, pose_th, wheels[0].sign * wheels[0].counts,
            wheels[1].sign * wheels[1].counts, resets, free_running ? 0.0 : lag(), lag_max,
            lag_lost, rx_at);
  } else if (!strcmp(word, "load") && (n = sscanf(line, "%*s %lf %lf %lf", &l, &r, &at)) >= 2) {
    wheels[0].pending_load = l;
    wheels[1].pending_load = r;
    load_at = n == 3 ? at : 0.0;
    fprintf(ctl, "OK load\n");
  } else if (!strcmp(word, "reset")) {
    avr_reset(avr);
    fprintf(ctl, "OK reset\n");
  } else if (!strcmp(word, "quit")) {
    fprintf(ctl, "OK quit\n");
    fflush(ctl);
    _exit(0);
  } else {
    fprintf(ctl, "ERR unknown command: %s", line);
  }
  fflush(ctl);
}

/* Host bytes in and out, control lines; in paced mode wait here until real time catches up. */
static void poll_io(double wait)
{
  static char line[256];
  static size_t line_len;
  fd_set readable;
  struct timeval tv = {(time_t)wait, (suseconds_t)((wait - (time_t)wait) * 1e6)};
  FD_ZERO(&readable);
  FD_SET(master_fd, &readable);
  FD_SET(0, &readable);
  int ready = select(master_fd + 1, &readable, NULL, NULL, &tv);
  if (ready > 0 && FD_ISSET(master_fd, &readable) && rx_len < sizeof rx_buf) {
    ssize_t got = read(master_fd, rx_buf + rx_len, sizeof rx_buf - rx_len);
    if (got > 0) {
      rx_len += (size_t)got;
      rx_at = sim_time();  /* they reach the UART now: the MCU's view of their arrival */
    }
  }
  if (ready > 0 && FD_ISSET(0, &readable)) {
    char c;
    ssize_t got;
    while ((got = read(0, &c, 1)) == 1) {
      if (c == '\n' || line_len == sizeof line - 2) {
        line[line_len++] = '\n';
        line[line_len] = 0;
        command(line);
        line_len = 0;
      } else {
        line[line_len++] = c;
      }
      if (c == '\n') break;
    }
    if (got == 0) _exit(0);  /* stdin closed: the test is gone */
  }
  size_t pushed = 0;
  avr_irq_t *in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
  while (pushed < rx_len && !uart_xoff) {
    avr_raise_irq(in, rx_buf[pushed++]);
  }
  memmove(rx_buf, rx_buf + pushed, rx_len - pushed);
  rx_len -= pushed;
  if (tx_len) {
    ssize_t put = write(master_fd, tx_buf, tx_len);
    if (put < 0) put = (ssize_t)tx_len;  /* nobody reading: a UART drops it too */
    memmove(tx_buf, tx_buf + put, tx_len - (size_t)put);
    tx_len -= (size_t)put;
  }
}

static void usage(const char *name)
{
  fprintf(stderr,
          "usage: %s [--free-running | --time-scale K] [--max-speed RAD_S] [--tau S]\n"
          "          [--stall-torque NM]\n"
          "          [--counts-per-turn N] FIRMWARE.elf\n"
          "stdout: 'PTY <path>' first, then one reply line per control command.\n"
          "stdin commands: truth | load LEFT_NM RIGHT_NM [AT_SIM_S] | reset | quit\n", name);
  exit(2);
}

int main(int argc, char **argv)
{
  const char *elf = NULL;
  for (int i = 1; i < argc; ++i) {
    if (!strcmp(argv[i], "--free-running")) free_running = 1;
    else if (!strcmp(argv[i], "--time-scale") && i + 1 < argc) time_scale = atof(argv[++i]);
    else if (!strcmp(argv[i], "--max-speed") && i + 1 < argc) w_max = atof(argv[++i]);
    else if (!strcmp(argv[i], "--tau") && i + 1 < argc) tau = atof(argv[++i]);
    else if (!strcmp(argv[i], "--stall-torque") && i + 1 < argc) stall_torque = atof(argv[++i]);
    else if (!strcmp(argv[i], "--counts-per-turn") && i + 1 < argc)
      counts_per_turn = atof(argv[++i]);
    else if (argv[i][0] == '-' || elf) usage(argv[0]);
    else elf = argv[i];
  }
  if (!elf || w_max <= 0 || tau <= 0 || stall_torque <= 0 || counts_per_turn <= 0 ||
      !(time_scale >= 1.0)) usage(argv[0]);

  /* The control channel keeps the real stdout; simavr's own prints go to stderr. */
  ctl = fdopen(dup(1), "w");
  dup2(2, 1);
  fcntl(0, F_SETFL, fcntl(0, F_GETFL) | O_NONBLOCK);

  elf_firmware_t fw;
  memset(&fw, 0, sizeof fw);
  if (elf_read_firmware(elf, &fw) != 0) {
    fprintf(stderr, "wmr_sim: cannot read %s\n", elf);
    return 1;
  }
  strcpy(fw.mmcu, "atmega328p");  /* Arduino ELFs carry no MCU section */
  fw.frequency = FREQUENCY;
  avr = avr_make_mcu_by_name(fw.mmcu);
  if (!avr) return 1;
  avr_init(avr);
  avr_load_firmware(avr, &fw);
  avr->log = LOG_ERROR;
  avr->sleep = no_sleep;
  core_reset = avr->reset;
  avr->reset = on_reset;

  uint32_t flags = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
  flags &= ~(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                          on_uart_out, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                          on_xoff, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                          on_xon, NULL);
  for (int i = 0; i < 2; ++i) {
    struct wheel *w = &wheels[i];
    w->pwm_irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(w->pwm_port), w->pwm_bit);
    w->dir_irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(w->dir_port), w->dir_bit);
    w->a_irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), w->enc_a_bit);
    w->b_irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), w->enc_b_bit);
    avr_irq_register_notify(w->pwm_irq, on_pwm, w);
    drive_encoder(w);
  }

  char name[128];
  if (openpty(&master_fd, &slave_fd, name, NULL, NULL) != 0) {
    perror("wmr_sim: openpty");
    return 1;
  }
  struct termios raw;
  tcgetattr(slave_fd, &raw);
  cfmakeraw(&raw);
  tcsetattr(slave_fd, TCSANOW, &raw);
  fcntl(master_fd, F_SETFL, fcntl(master_fd, F_GETFL) | O_NONBLOCK);
  /* slave_fd stays open: reads of the master then never fail with EIO between hosts. */
  fprintf(ctl, "PTY %s\n", name);
  fflush(ctl);

  resets = (unsigned long)-1;
  after_reset();
  wall0 = wall_time();
  sim0 = sim_time();
  avr_cycle_count_t next_poll = avr->cycle + POLL_CYCLES;
  for (;;) {
    if (reset_seen) after_reset();
    int state = avr_run(avr);
    if (state == cpu_Done || state == cpu_Crashed) {
      fprintf(stderr, "wmr_sim: MCU stopped (state %d) at %.6f s\n", state, sim_time());
      fflush(NULL);
      _exit(1);  /* never uart stop functions or joins: just exit */
    }
    if (avr->cycle < next_poll) continue;
    next_poll = avr->cycle + POLL_CYCLES;
    double wait = 0.0;
    if (!free_running) {
      double behind = lag();
      if (behind < 0.0) {
        wait = -behind;
      } else {
        if (behind > lag_max) lag_max = behind;
        if (behind > CATCH_UP_LIMIT) {  /* stopped, not slow: start afresh from now */
          wall0 += behind;
          lag_lost += behind;
        }
      }
    }
    poll_io(wait);
  }
}
