/* wmr serial protocol core; see wmr_protocol.h and docs/serial_protocol.md. */
#include "wmr_protocol.h"

#include <string.h>

uint32_t wmr_crc32(const uint8_t *data, uint16_t len)
{
  uint32_t crc = 0xFFFFFFFFUL;
  uint16_t i;
  uint8_t bit;
  for (i = 0; i < len; ++i) {
    crc ^= data[i];
    for (bit = 0; bit < 8; ++bit) {
      /* Bitwise, reflected: no 1 KiB table in an ATmega's 2.5 KiB of RAM. */
      crc = (crc & 1UL) ? (crc >> 1) ^ 0xEDB88320UL : (crc >> 1);
    }
  }
  return crc ^ 0xFFFFFFFFUL;
}

uint16_t wmr_cobs_encode(const uint8_t *in, uint16_t len, uint8_t *out)
{
  uint16_t code_index = 0;
  uint16_t out_len = 1;
  uint8_t code = 1;
  uint16_t i;
  for (i = 0; i < len; ++i) {
    if (in[i] == 0) {
      out[code_index] = code;
      code_index = out_len++;
      code = 1;
      continue;
    }
    out[out_len++] = in[i];
    if (++code == 0xFF) {
      out[code_index] = code;
      code_index = out_len++;
      code = 1;
    }
  }
  out[code_index] = code;
  return out_len;
}

int16_t wmr_cobs_decode(const uint8_t *in, uint16_t len, uint8_t *out, uint16_t cap)
{
  uint16_t index = 0;
  uint16_t out_len = 0;
  while (index < len) {
    uint8_t code = in[index];
    uint16_t end = (uint16_t)(index + code);
    uint16_t i;
    if (code == 0 || end > len) {
      return -1;
    }
    for (i = (uint16_t)(index + 1); i < end; ++i) {
      if (in[i] == 0 || out_len >= cap) {
        return -1;
      }
      out[out_len++] = in[i];
    }
    index = end;
    if (code != 0xFF && index < len) {
      if (out_len >= cap) {
        return -1;
      }
      out[out_len++] = 0;
    }
  }
  return (int16_t)out_len;
}

int8_t wmr_payload_size(uint8_t type)
{
  switch (type) {
    case WMR_MSG_HELLO: return 1;
    case WMR_MSG_SET_SPEED: return 8;
    case WMR_MSG_STOP: return 0;
    case WMR_MSG_RESET_COUNTERS: return 0;
    case WMR_MSG_SET_PID: return 16;
    case WMR_MSG_SET_CONFIG: return 4;
    case WMR_MSG_HELLO_REPLY: return 14;
    case WMR_MSG_ENCODER: return 14;
    case WMR_MSG_ACK: return 3;
    default: return -1;
  }
}

/* Little-endian helpers, independent of the host's byte order. */
static void put_u16(uint8_t *p, uint16_t v)
{
  p[0] = (uint8_t)v;
  p[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t *p, uint32_t v)
{
  p[0] = (uint8_t)v;
  p[1] = (uint8_t)(v >> 8);
  p[2] = (uint8_t)(v >> 16);
  p[3] = (uint8_t)(v >> 24);
}

static void put_f32(uint8_t *p, float v)
{
  uint32_t bits;
  memcpy(&bits, &v, sizeof bits);  /* IEEE-754 binary32 on AVR and on PCs */
  put_u32(p, bits);
}

static uint16_t get_u16(const uint8_t *p)
{
  return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));
}

static uint32_t get_u32(const uint8_t *p)
{
  return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) |
         ((uint32_t)p[3] << 24);
}

static float get_f32(const uint8_t *p)
{
  uint32_t bits = get_u32(p);
  float v;
  memcpy(&v, &bits, sizeof v);
  return v;
}

static void pack_payload(const wmr_msg_t *msg, uint8_t *p)
{
  switch (msg->type) {
    case WMR_MSG_HELLO:
      p[0] = msg->u.hello.host_version;
      break;
    case WMR_MSG_SET_SPEED:
      put_u32(p, (uint32_t)msg->u.set_speed.left);
      put_u32(p + 4, (uint32_t)msg->u.set_speed.right);
      break;
    case WMR_MSG_SET_PID:
      put_f32(p, msg->u.set_pid.kp);
      put_f32(p + 4, msg->u.set_pid.ki);
      put_f32(p + 8, msg->u.set_pid.kd);
      put_f32(p + 12, msg->u.set_pid.kf);
      break;
    case WMR_MSG_SET_CONFIG:
      put_u16(p, msg->u.set_config.sample_period_ms);
      put_u16(p + 2, msg->u.set_config.watchdog_ms);
      break;
    case WMR_MSG_HELLO_REPLY:
      p[0] = msg->u.hello_reply.protocol_version;
      p[1] = msg->u.hello_reply.fw_major;
      p[2] = msg->u.hello_reply.fw_minor;
      p[3] = msg->u.hello_reply.board;
      put_u16(p + 4, msg->u.hello_reply.boot_id);
      put_u16(p + 6, msg->u.hello_reply.sample_period_ms);
      put_u16(p + 8, msg->u.hello_reply.watchdog_ms);
      put_u32(p + 10, msg->u.hello_reply.time_us);
      break;
    case WMR_MSG_ENCODER:
      put_u32(p, msg->u.encoder.time_us);
      put_u32(p + 4, (uint32_t)msg->u.encoder.left);
      put_u32(p + 8, (uint32_t)msg->u.encoder.right);
      p[12] = msg->u.encoder.status;
      p[13] = msg->u.encoder.rx_errors;
      break;
    case WMR_MSG_ACK:
      p[0] = msg->u.ack.cmd_type;
      p[1] = msg->u.ack.cmd_seq;
      p[2] = msg->u.ack.result;
      break;
    default:  /* STOP, RESET_COUNTERS: no payload */
      break;
  }
}

static void unpack_payload(const uint8_t *p, wmr_msg_t *msg)
{
  switch (msg->type) {
    case WMR_MSG_HELLO:
      msg->u.hello.host_version = p[0];
      break;
    case WMR_MSG_SET_SPEED:
      msg->u.set_speed.left = (int32_t)get_u32(p);
      msg->u.set_speed.right = (int32_t)get_u32(p + 4);
      break;
    case WMR_MSG_SET_PID:
      msg->u.set_pid.kp = get_f32(p);
      msg->u.set_pid.ki = get_f32(p + 4);
      msg->u.set_pid.kd = get_f32(p + 8);
      msg->u.set_pid.kf = get_f32(p + 12);
      break;
    case WMR_MSG_SET_CONFIG:
      msg->u.set_config.sample_period_ms = get_u16(p);
      msg->u.set_config.watchdog_ms = get_u16(p + 2);
      break;
    case WMR_MSG_HELLO_REPLY:
      msg->u.hello_reply.protocol_version = p[0];
      msg->u.hello_reply.fw_major = p[1];
      msg->u.hello_reply.fw_minor = p[2];
      msg->u.hello_reply.board = p[3];
      msg->u.hello_reply.boot_id = get_u16(p + 4);
      msg->u.hello_reply.sample_period_ms = get_u16(p + 6);
      msg->u.hello_reply.watchdog_ms = get_u16(p + 8);
      msg->u.hello_reply.time_us = get_u32(p + 10);
      break;
    case WMR_MSG_ENCODER:
      msg->u.encoder.time_us = get_u32(p);
      msg->u.encoder.left = (int32_t)get_u32(p + 4);
      msg->u.encoder.right = (int32_t)get_u32(p + 8);
      msg->u.encoder.status = p[12];
      msg->u.encoder.rx_errors = p[13];
      break;
    case WMR_MSG_ACK:
      msg->u.ack.cmd_type = p[0];
      msg->u.ack.cmd_seq = p[1];
      msg->u.ack.result = p[2];
      break;
    default:
      break;
  }
}

uint16_t wmr_encode(const wmr_msg_t *msg, uint8_t *out, uint16_t cap)
{
  uint8_t raw[WMR_MAX_FRAME];
  int8_t size = wmr_payload_size(msg->type);
  uint16_t raw_len;
  uint16_t encoded_len;
  if (size < 0 || cap < WMR_MAX_WIRE) {
    return 0;
  }
  raw[0] = msg->type;
  raw[1] = msg->seq;
  pack_payload(msg, raw + WMR_HEADER_SIZE);
  raw_len = (uint16_t)(WMR_HEADER_SIZE + size);
  put_u32(raw + raw_len, wmr_crc32(raw, raw_len));
  raw_len = (uint16_t)(raw_len + WMR_CRC_SIZE);
  out[0] = WMR_DELIMITER;
  encoded_len = wmr_cobs_encode(raw, raw_len, out + 1);
  out[1 + encoded_len] = WMR_DELIMITER;
  return (uint16_t)(encoded_len + 2);
}

uint8_t wmr_decode_block(const uint8_t *block, uint16_t len, wmr_msg_t *msg)
{
  uint8_t raw[WMR_MAX_FRAME];
  int16_t raw_len;
  int8_t size;
  uint16_t body_len;
  if (len > WMR_MAX_ENCODED) {
    return WMR_DECODE_FORMAT;
  }
  raw_len = wmr_cobs_decode(block, len, raw, sizeof raw);
  if (raw_len < WMR_HEADER_SIZE + WMR_CRC_SIZE) {
    return WMR_DECODE_FORMAT;
  }
  body_len = (uint16_t)(raw_len - WMR_CRC_SIZE);
  if (get_u32(raw + body_len) != wmr_crc32(raw, body_len)) {
    return WMR_DECODE_CRC;
  }
  size = wmr_payload_size(raw[0]);
  if (size < 0 || body_len != (uint16_t)(WMR_HEADER_SIZE + size)) {
    return WMR_DECODE_FORMAT;
  }
  msg->type = raw[0];
  msg->seq = raw[1];
  unpack_payload(raw + WMR_HEADER_SIZE, msg);
  return WMR_DECODE_OK;
}

void wmr_parser_init(wmr_parser_t *parser)
{
  memset(parser, 0, sizeof *parser);
}

uint8_t wmr_parser_feed(wmr_parser_t *parser, uint8_t byte, wmr_msg_t *msg)
{
  uint8_t result;
  if (byte != WMR_DELIMITER) {
    if (parser->discarding) {
      return 0;
    }
    if (parser->len >= WMR_MAX_ENCODED) {
      /* Longer than any frame: drop it up to the next delimiter. */
      ++parser->overflows;
      parser->len = 0;
      parser->discarding = 1;
      return 0;
    }
    parser->buf[parser->len++] = byte;
    return 0;
  }
  if (parser->discarding) {
    parser->discarding = 0;
    return 0;
  }
  if (parser->len == 0) {
    return 0;  /* empty block between two delimiters */
  }
  result = wmr_decode_block(parser->buf, parser->len, msg);
  parser->len = 0;
  if (result == WMR_DECODE_OK) {
    ++parser->frames;
    return 1;
  }
  if (result == WMR_DECODE_CRC) {
    ++parser->crc_errors;
  } else {
    ++parser->format_errors;
  }
  return 0;
}
