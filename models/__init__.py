"""The MJCF of the robot (snake.xml) and its model card, installed as package data of snake_mj."""
