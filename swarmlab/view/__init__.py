"""The live view: `./swarm view` (node), what it draws (scene) and its page (page/)."""
