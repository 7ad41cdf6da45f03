/*
 * wmr serial protocol core: CRC-32, COBS framing, message packing and an
 * incremental parser.  Plain C99, no allocation, no I/O: it builds for the
 * AVR sketch and natively for the unit test (firmware/test/).
 * Specification: docs/serial_protocol.md.
 */
#ifndef WMR_PROTOCOL_H
#define WMR_PROTOCOL_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define WMR_PROTOCOL_VERSION 1
#define WMR_DELIMITER 0x00
#define WMR_HEADER_SIZE 2
#define WMR_CRC_SIZE 4
#define WMR_MAX_FRAME 32                    /* decoded: type, seq, payload, crc */
#define WMR_MAX_ENCODED (WMR_MAX_FRAME + 1) /* COBS of a frame, no delimiters */
#define WMR_MAX_WIRE (WMR_MAX_ENCODED + 2)  /* with the leading and trailing zero */

enum wmr_msg_type {
  WMR_MSG_HELLO = 0x01,
  WMR_MSG_SET_SPEED = 0x02,
  WMR_MSG_STOP = 0x03,
  WMR_MSG_RESET_COUNTERS = 0x04,
  WMR_MSG_SET_PID = 0x05,
  WMR_MSG_SET_CONFIG = 0x06,
  WMR_MSG_HELLO_REPLY = 0x81,
  WMR_MSG_ENCODER = 0x82,
  WMR_MSG_ACK = 0x83
};

enum wmr_status_flag {
  WMR_STATUS_BOOT = 0x01,
  WMR_STATUS_WATCHDOG = 0x02,
  WMR_STATUS_COUNTERS_ZEROED = 0x04,
  WMR_STATUS_SATURATED = 0x08
};

enum wmr_ack_result {
  WMR_ACK_OK = 0,
  WMR_ACK_BAD_ARG = 1,
  WMR_ACK_UNSUPPORTED = 2,
  WMR_ACK_BAD_VERSION = 3
};

enum wmr_board {
  WMR_BOARD_UNKNOWN = 0,
  WMR_BOARD_UNO = 1,
  WMR_BOARD_LEONARDO = 2,
  WMR_BOARD_YUN = 3,
  WMR_BOARD_EMULATOR = 0x10
};

/* Result of decoding one block. */
enum wmr_decode_result {
  WMR_DECODE_OK = 0,
  WMR_DECODE_CRC = 1,    /* CRC mismatch */
  WMR_DECODE_FORMAT = 2  /* bad COBS, too short, unknown type, wrong payload size */
};

typedef struct { uint8_t host_version; } wmr_hello_t;
typedef struct { int32_t left; int32_t right; } wmr_set_speed_t;        /* counts/s */
typedef struct { float kp; float ki; float kd; float kf; } wmr_set_pid_t;
typedef struct { uint16_t sample_period_ms; uint16_t watchdog_ms; } wmr_set_config_t;
typedef struct {
  uint8_t protocol_version;
  uint8_t fw_major;
  uint8_t fw_minor;
  uint8_t board;
  uint16_t boot_id;
  uint16_t sample_period_ms;
  uint16_t watchdog_ms;
  uint32_t time_us;
} wmr_hello_reply_t;
typedef struct {
  uint32_t time_us;
  int32_t left;
  int32_t right;
  uint8_t status;
  uint8_t rx_errors;
} wmr_encoder_t;
typedef struct { uint8_t cmd_type; uint8_t cmd_seq; uint8_t result; } wmr_ack_t;

typedef struct {
  uint8_t type;
  uint8_t seq;
  union {
    wmr_hello_t hello;
    wmr_set_speed_t set_speed;
    wmr_set_pid_t set_pid;
    wmr_set_config_t set_config;
    wmr_hello_reply_t hello_reply;
    wmr_encoder_t encoder;
    wmr_ack_t ack;
  } u;
} wmr_msg_t;

typedef struct {
  uint8_t buf[WMR_MAX_ENCODED];
  uint8_t len;
  uint8_t discarding;
  uint16_t frames;
  uint16_t crc_errors;
  uint16_t format_errors;
  uint16_t overflows;
} wmr_parser_t;

/* CRC-32/ISO-HDLC: poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF. */
uint32_t wmr_crc32(const uint8_t *data, uint16_t len);

/* COBS encode; out needs len + len / 254 + 1 bytes. Returns the encoded length. */
uint16_t wmr_cobs_encode(const uint8_t *in, uint16_t len, uint8_t *out);

/* COBS decode into out (capacity cap). Returns the decoded length, or -1. */
int16_t wmr_cobs_decode(const uint8_t *in, uint16_t len, uint8_t *out, uint16_t cap);

/* Payload size of a message type, or -1 for an unknown type. */
int8_t wmr_payload_size(uint8_t type);

/* Encode msg (type, seq and the matching union member) as wire bytes,
 * both delimiters included. Returns the length, or 0 (unknown type, no room). */
uint16_t wmr_encode(const wmr_msg_t *msg, uint8_t *out, uint16_t cap);

/* Decode one block (bytes between two delimiters). Returns a wmr_decode_result. */
uint8_t wmr_decode_block(const uint8_t *block, uint16_t len, wmr_msg_t *msg);

void wmr_parser_init(wmr_parser_t *parser);

/* Feed one received byte. Returns 1 when it completed a valid frame, put in msg. */
uint8_t wmr_parser_feed(wmr_parser_t *parser, uint8_t byte, wmr_msg_t *msg);

#ifdef __cplusplus
}
#endif

#endif /* WMR_PROTOCOL_H */
